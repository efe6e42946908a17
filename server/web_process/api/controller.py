"""Controller parameters: read them, change them (validated, persisted, logged)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field, create_model

from server.web_process.api.deps import ClientDep, StageDep
from server.web_process.api.schemas import ErrorOut
from server.wire import ops
from sim.controller_config import READ_ONLY_FIELDS, TUNABLE_BOUNDS

router = APIRouter(prefix="/api", tags=["controller"])


def _tunable(lo: float, hi: float) -> Any:
    return (
        Annotated[float, Field(ge=lo, le=hi, strict=True, allow_inf_nan=False)] | None,
        Field(None, description=f"within [{lo:g}, {hi:g}]"),
    )


# One field per tunable parameter, bounded as ``sim.controller_config.TUNABLE_BOUNDS`` says
# (the stage side judges by the same table); what depends on the combination (the
# closed-loop poles) is the controller's to judge, and a refusal there is a 409.
ControllerIn = create_model(
    "ControllerIn",
    __config__=ConfigDict(extra="forbid"),
    __doc__="The tunable parameters; give only those to change (others keep their values).",
    **{name: _tunable(lo, hi) for name, (lo, hi) in TUNABLE_BOUNDS.items()},
)


class ControllerOut(BaseModel):
    parameters: dict[str, Any] = Field(description="every parameter, unit-suffixed")
    read_only: list[str] = Field(description="set by the stage or a calibration, not here")


def _answer(parameters: dict[str, Any]) -> ControllerOut:
    return ControllerOut(parameters=parameters, read_only=sorted(READ_ONLY_FIELDS))


@router.get("/controller", response_model=ControllerOut)
async def get_controller(stage: StageDep) -> ControllerOut:
    """Gains, shaping, estimator, on-target tolerance (GCS 0x07000900) and settle window."""
    return _answer(await stage.call(ops.CONTROLLER_GET, ops.NoArgs()))


@router.put(
    "/controller",
    response_model=ControllerOut,
    responses={409: {"model": ErrorOut, "description": "refused: an unstable combination"}},
)
async def put_controller(
    body: ControllerIn,
    stage: StageDep,
    client: ClientDep,
) -> ControllerOut | JSONResponse:
    """Change parameters; a set with a closed-loop pole outside the unit circle is refused."""
    changes = body.model_dump(exclude_none=True)
    if not changes:  # nothing to change: answer what is in force
        return _answer(await stage.call(ops.CONTROLLER_GET, ops.NoArgs()))
    try:
        return _answer(await stage.call(ops.CONTROLLER_SET, ops.ControllerSetArgs(changes, client)))
    except ValueError as exc:  # the controller's own refusal, in the shape of every 409
        refusal = {"detail": str(exc), "error": "ControllerRefused", "violations": []}
        return JSONResponse(refusal, status_code=409)
