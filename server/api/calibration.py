"""Calibration routes: apply a model to the console, list, export, import and revert versions.

The stage process applies (``ControlLoop.apply_calibration``: the kinematics object swapped
between two ticks) and keeps the versions (``server.calibrations``); this side reads the
versions and a calibrate run's stored fit directly, and sends only the model across.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException
from fastapi import Path as PathParam
from pydantic import BaseModel, ConfigDict, Field

from server.api.deps import ClientDep, LoopDep, SettingsDep, StoreDep
from server.api.schemas import ErrorOut
from server.calibrations import EQ5, CalibrationStore, Version
from server.loop_api import LoopApi
from server.settings import Settings
from server.store import Store
from sim.kinematics import StageKinematics
from sim.models import LinearModel

router = APIRouter(prefix="/api/calibration", tags=["calibration"])

PoseErrors = dict[Literal["x_um", "y_um", "gamma_urad"], float]
Validation = dict[Literal["eq5", "identified"], PoseErrors]


class ModelIn(BaseModel):
    """A model (``sim.models`` JSON, e.g. an export's ``model``), to import and apply."""

    model_config = ConfigDict(extra="forbid")

    model: dict[str, Any] = Field(description="kind, version and parameters")
    validation: Validation | None = Field(None, description="held-out errors, kept with it")


class FromRunIn(BaseModel):
    """A finished calibrate run whose fitted model to apply."""

    model_config = ConfigDict(extra="forbid")

    run_id: Annotated[int, Field(ge=1, le=2**62)]


CalibrationIn = ModelIn | FromRunIn


class RevertIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    version: Annotated[int, Field(ge=1, le=10**9)] | Literal["eq5"]


class AppliedOut(BaseModel):
    active: int | Literal["eq5"]
    kinematics_version: int = Field(description="bumped at every swap of the kinematics")
    model: dict[str, Any]
    open_loop_error: dict[str, Any] | None = Field(
        description="held-out mean |error| with eq. 5 (before) and with this model "
        "(after), from the calibrate run's validation; None when none is known"
    )


_REFUSED: dict[int | str, dict[str, Any]] = {
    404: {"description": "no such run or version"},
    409: {"model": ErrorOut, "description": "the setpoint would be out of stroke, or busy"},
    422: {"description": "not a valid model"},
}


def _store(settings: Settings) -> CalibrationStore:
    return CalibrationStore(settings.data_dir / "calibrations")


@router.get("")
async def get_calibration(loop: LoopDep, settings: SettingsDep) -> dict[str, Any]:
    """The calibration in force (its model) and every stored version."""
    store = _store(settings)
    return {
        "active": store.active(),
        "kinematics_version": loop.snapshot().kinematics_version,
        "model": loop.kinematics.model_dict(),
        "history": store.history(),
    }


@router.get("/versions/{version}", responses={404: {"description": "no such version"}})
async def export_calibration(
    version: Annotated[str, PathParam(pattern=r"^(eq5|\d{1,9})$")], settings: SettingsDep
) -> dict[str, Any]:
    """One version as JSON, to keep or import elsewhere (``eq5``: the paper's Jacobian)."""
    if version == EQ5:
        eq5 = LinearModel(StageKinematics.default().jacobian).to_dict()
        return {"version": EQ5, "model": eq5, "source": "paper", "validation": None}
    try:
        return _store(settings).load(int(version))
    except KeyError as exc:
        raise HTTPException(404, str(exc)) from None


def _from_run(store: Store, run_id: int) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """The model a finished calibrate run fitted, and its held-out validation."""
    rec = store.run(run_id)
    if rec is None:
        raise HTTPException(404, f"no run {run_id}")
    if rec.kind != "calibrate" or rec.status != "completed":
        raise HTTPException(422, f"run {run_id} is a {rec.status} {rec.kind} run, "
                                 "not a completed calibrate run")  # fmt: skip
    result = store.result(run_id) or {}
    model = (result.get("fit") or {}).get("model")
    if not isinstance(model, dict):
        raise HTTPException(422, f"run {run_id} stored no fitted model")
    return model, result.get("validation")


def _applied(result: dict[str, Any], validation: dict[str, Any] | None) -> AppliedOut:
    error = None
    if validation is not None and "eq5" in validation and "identified" in validation:
        error = {"before_eq5": validation["eq5"], "after": validation["identified"],
                 "source": "held-out validation of the fit"}  # fmt: skip
    return AppliedOut(**result, open_loop_error=error)


def _apply(loop: LoopApi, model: Any, client: str, validation: Any) -> dict[str, Any]:
    try:
        return loop.apply_calibration(model, client, validation)
    except ValueError as exc:  # the model's own refusal (shape, kind, folding)
        raise HTTPException(422, str(exc)) from None


@router.post("", response_model=AppliedOut, responses=_REFUSED)
def apply_calibration(
    body: CalibrationIn, loop: LoopDep, store: StoreDep, client: ClientDep
) -> AppliedOut:
    """Apply a model, or a calibrate run's fit: control, reachability and views swap at once."""
    model: Any
    validation: dict[str, Any] | None
    if isinstance(body, FromRunIn):
        model, validation = _from_run(store, body.run_id)
    else:
        model = body.model
        validation = None if body.validation is None else body.model_dump()["validation"]
    return _applied(_apply(loop, model, client, validation), validation)


@router.post("/revert", response_model=AppliedOut, responses=_REFUSED)
def revert_calibration(
    body: RevertIn, loop: LoopDep, settings: SettingsDep, client: ClientDep
) -> AppliedOut:
    """Make a stored version (or ``eq5``) the one in force again."""
    version: Version = body.version
    validation = None
    if version != EQ5:
        try:
            validation = _store(settings).load(int(version)).get("validation")
        except KeyError as exc:
            raise HTTPException(404, str(exc)) from None
    try:
        result = loop.revert_calibration(version, client)
    except (KeyError, ValueError) as exc:
        raise HTTPException(422, str(exc)) from None
    return _applied(result, validation)
