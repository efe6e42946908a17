"""Controller parameters: read them, change them (validated, persisted, logged)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

from server.api.deps import ClientDep, LoopDep
from server.api.schemas import ErrorOut
from server.loop import READ_ONLY_PARAMETERS

router = APIRouter(prefix="/api", tags=["controller"])

# Bounds every valid set obeys; what depends on the combination (the closed-loop poles) is
# the controller's to judge, and a refusal there is a 409 like an unreachable pose.


Positive = Annotated[float, Field(gt=0, le=1e15, strict=True)] | None
NonNegative = Annotated[float, Field(ge=0, le=1e15, strict=True)] | None


class ControllerIn(BaseModel):
    """The tunable parameters; give only those to change (others keep their values)."""

    model_config = ConfigDict(extra="forbid")

    tolerance_x_um: Positive = None
    tolerance_y_um: Positive = None
    tolerance_gamma_urad: Positive = None
    sensor_noise_x_um: Positive = None
    sensor_noise_y_um: Positive = None
    sensor_noise_gamma_urad: Positive = None
    settle_window_s: NonNegative = None
    ki_per_s: Positive = None
    estimator_tau_s: NonNegative = None
    model_drift_ratio: NonNegative = None
    motion_blur_ratio: NonNegative = None
    move_time_min_s: NonNegative = None
    velocity_um_per_s: Positive = None
    accel_um_per_s2: Positive = None
    jerk_um_per_s3: Positive = None
    servo_lag_s: NonNegative = None
    mismatch_ratio: Annotated[float, Field(ge=0, lt=1, strict=True)] | None = None


class ControllerOut(BaseModel):
    parameters: dict[str, Any] = Field(description="every parameter, unit-suffixed")
    read_only: list[str] = Field(description="set by the stage or a calibration, not here")


def _answer(parameters: dict[str, Any]) -> ControllerOut:
    return ControllerOut(parameters=parameters, read_only=sorted(READ_ONLY_PARAMETERS))


@router.get("/controller", response_model=ControllerOut)
async def get_controller(loop: LoopDep) -> ControllerOut:
    """Gains, shaping, estimator, on-target tolerance (GCS 0x07000900) and settle window."""
    return _answer(loop.controller_parameters())


@router.put(
    "/controller",
    response_model=ControllerOut,
    responses={409: {"model": ErrorOut, "description": "refused: an unstable combination"}},
)
async def put_controller(
    body: ControllerIn, loop: LoopDep, client: ClientDep
) -> ControllerOut | JSONResponse:
    """Change parameters; a set with a closed-loop pole outside the unit circle is refused."""
    changes = body.model_dump(exclude_none=True)
    if not changes:  # nothing to change: answer what is in force
        return _answer(loop.controller_parameters())
    try:
        return _answer(loop.configure_controller(changes, client))
    except ValueError as exc:  # the controller's own refusal, in the shape of every 409
        refusal = {"detail": str(exc), "error": "ControllerRefused", "violations": []}
        return JSONResponse(refusal, status_code=409)
