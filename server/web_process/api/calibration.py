"""Calibration routes: apply a model to the console, list, export, import and revert versions.

The stage process applies (``ControlLoop.apply_calibration``: the kinematics object swapped
between two ticks) and keeps the versions (``server.common.calibrations``); this side reads the
versions and a calibrate run's stored fit directly, and sends only the model across.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException
from fastapi import Path as PathParam
from pydantic import BaseModel, ConfigDict, Field
from starlette.concurrency import run_in_threadpool

from server.common.calibrations import EQ5, CalibrationStore, Version
from server.common.errors import CalibrationError
from server.common.settings import Settings
from server.common.store import Store
from server.web_process.api.deps import ClientDep, SettingsDep, StageDep, StoreDep
from server.web_process.api.schemas import ErrorOut
from server.wire import ops
from server.wire.port import StagePort
from sim.kinematics import StageKinematics
from sim.models import TERM_NAMES, LinearModel

router = APIRouter(prefix="/api/calibration", tags=["calibration"])

PoseErrors = dict[Literal["x_um", "y_um", "gamma_urad"], float]
Validation = dict[Literal["eq5", "identified"], PoseErrors]


# A model's numbers: finite, and far beyond any real stage (µm/µm, µrad/µm, per µm²): the
# bounds catch typos; whether the model can control the stage is judged by the stage (409).
Coefficient = Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False)]
Row3 = Annotated[list[Coefficient], Field(min_length=3, max_length=3)]
Row6 = Annotated[list[Coefficient], Field(min_length=6, max_length=6)]
Matrix3 = Annotated[list[Row3], Field(min_length=3, max_length=3)]
Matrix3x6 = Annotated[list[Row6], Field(min_length=3, max_length=3)]
BoxUm = Annotated[
    list[Annotated[float, Field(ge=-1000, le=1000, allow_inf_nan=False)]],
    Field(min_length=2, max_length=2),
]


# ``sim.models.TERM_NAMES``, each at its place: a fixed tuple, so the schema itself says the order.
Terms = tuple[
    Literal["l1*l1"], Literal["l1*l2"], Literal["l1*l3"],
    Literal["l2*l2"], Literal["l2*l3"], Literal["l3*l3"],
]  # fmt: skip
# JSON has no tuple: the list is read as one even in the strict documents below.
TermsIn = Annotated[Terms, Field(strict=False)]


class LinearModelDoc(BaseModel):
    """A constant Jacobian (eq. 5's form): rows x, y (µm/µm) and γ (µrad/µm)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    kind: Literal["linear"]
    version: Literal[1]
    jacobian: Matrix3


class QuadraticModelDoc(BaseModel):
    """pose = A l + C (l ⊗ l), fitted over the box ``box_um`` (µm)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    kind: Literal["quadratic"]
    version: Literal[1]
    linear: Matrix3
    quadratic: Matrix3x6
    terms: TermsIn | None = Field(None, description=f"the columns of quadratic: {TERM_NAMES}")
    box_um: BoxUm


ModelDoc = Annotated[LinearModelDoc | QuadraticModelDoc, Field(discriminator="kind")]


class ModelIn(BaseModel):
    """A model (``sim.models`` JSON, e.g. an export's ``model``), to import and apply."""

    model_config = ConfigDict(extra="forbid")

    model: ModelDoc = Field(description="kind, version and parameters")
    validation: Validation | None = Field(None, description="held-out errors, kept with it")


class FromRunIn(BaseModel):
    """A finished calibrate run whose fitted model to apply."""

    model_config = ConfigDict(extra="forbid")

    run_id: Annotated[int, Field(ge=1, le=2**53 - 1)]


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
async def get_calibration(stage: StageDep, settings: SettingsDep) -> dict[str, Any]:
    """The calibration in force (its model) and every stored version."""
    store = _store(settings)
    active, history = await run_in_threadpool(lambda: (store.active(), store.history()))
    return {
        "active": active,
        "kinematics_version": stage.snapshot().kinematics_version,
        "model": stage.kinematics.model_dict(),
        "history": history,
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
        raise CalibrationError(f"run {run_id} is a {rec.status} {rec.kind} run, "
                                 "not a completed calibrate run")  # fmt: skip
    result = store.result(run_id) or {}
    model = (result.get("fit") or {}).get("model")
    if not isinstance(model, dict):
        raise CalibrationError(f"run {run_id} stored no fitted model")
    return model, result.get("validation")


def _applied(result: dict[str, Any], validation: dict[str, Any] | None) -> AppliedOut:
    error = None
    if validation is not None and "eq5" in validation and "identified" in validation:
        error = {"before_eq5": validation["eq5"], "after": validation["identified"],
                 "source": "held-out validation of the fit"}  # fmt: skip
    return AppliedOut(**result, open_loop_error=error)


async def _apply(stage: StagePort, model: Any, client: str, validation: Any) -> dict[str, Any]:
    try:
        args = ops.CalibrationArgs(model, client, validation)
        return await stage.call(ops.CALIBRATION_APPLY, args)
    except ValueError as exc:  # the stage keeps none (no data directory): not this request's
        raise CalibrationError(str(exc)) from None


@router.post("", response_model=AppliedOut, responses=_REFUSED)
async def apply_calibration(
    body: CalibrationIn, stage: StageDep, store: StoreDep, client: ClientDep
) -> AppliedOut:
    """Apply a model, or a calibrate run's fit: control, reachability and views swap at once."""
    model: Any
    validation: dict[str, Any] | None
    if isinstance(body, FromRunIn):
        model, validation = await run_in_threadpool(_from_run, store, body.run_id)
    else:
        model = body.model.model_dump(mode="json", exclude_none=True)
        validation = None if body.validation is None else body.model_dump()["validation"]
    return _applied(await _apply(stage, model, client, validation), validation)


@router.post("/revert", response_model=AppliedOut, responses=_REFUSED)
async def revert_calibration(
    body: RevertIn, stage: StageDep, settings: SettingsDep, client: ClientDep
) -> AppliedOut:
    """Make a stored version (or ``eq5``) the one in force again."""
    version: Version = body.version
    validation = None
    if version != EQ5:
        try:
            doc = await run_in_threadpool(_store(settings).load, int(version))
            validation = doc.get("validation")
        except KeyError as exc:
            raise HTTPException(404, str(exc)) from None
    try:
        result = await stage.call(ops.CALIBRATION_REVERT, ops.RevertArgs(version, client))
    except KeyError as exc:  # removed since it was read here
        raise HTTPException(404, str(exc)) from None
    except ValueError as exc:
        raise CalibrationError(str(exc)) from None
    return _applied(result, validation)
