"""Request and response models of the REST API: strict, finite, unit-suffixed.

Requests are strict (no bool or string silently becoming a number), forbid unknown
fields and accept finite floats only; a value out of the sane range is a 422, a pose
the workspace cannot reach is a 409 decided by the loop.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    field_validator,
)

from server.common.run_specs import MAX_UM, LoopName, PoseIn, _Strict


class MoveIn(PoseIn):
    """An absolute move; with ``wait`` the answer comes once on target."""

    wait: bool = False
    timeout_s: Annotated[float, Field(gt=0, le=60, allow_inf_nan=False)] = 5.0
    controller_record: bool = Field(
        False,
        description="also take the controller's own servo-rate record of this move (GCS: "
        "DRR?), added to GET /api/moves/{move_id}/trace; 409 on a stage without one",
    )


class JogIn(_Strict):
    """A relative move of the setpoint along one axis: µm for x and y, µrad for gamma."""

    axis: Literal["x", "y", "gamma"]
    step: Annotated[float, Field(ge=-MAX_UM, le=MAX_UM, allow_inf_nan=False)]


class LoopIn(_Strict):
    mode: LoopName


class ServoIn(_Strict):
    """The inner servo (strain-gauge loop) of PZTs 1-3 on or off, as GCS's SVO."""

    pzt: Annotated[
        list[Literal[1, 2, 3]],
        Field(min_length=1, max_length=3, json_schema_extra={"uniqueItems": True}),
    ]
    on: bool

    @field_validator("pzt")
    @classmethod
    def _once_each(cls, pzt: list[int]) -> list[int]:
        if len(set(pzt)) != len(pzt):
            raise ValueError("name each PZT once")
        return pzt


# --- responses -------------------------------------------------------------------


class PoseOut(BaseModel):
    x_um: float
    y_um: float
    gamma_urad: float


class ActuatorsOut(BaseModel):
    target_um: list[float] = Field(min_length=3, max_length=3)
    measured_um: list[float] = Field(min_length=3, max_length=3, description="strain gauges")
    voltage_v: list[float] = Field(min_length=3, max_length=3)
    true_um: list[float] | None = Field(None, description="true extensions, simulator only")
    saturated: list[bool] = Field(min_length=3, max_length=3)
    servo_on: list[bool] = Field(
        min_length=3, max_length=3, description="the inner servo of PZT 1-3 on (SVO?)"
    )


class OnTargetAxesOut(BaseModel):
    x: bool
    y: bool
    gamma: bool


class LoopStatsOut(BaseModel):
    rate_hz: float
    clock: Literal["wall", "virtual"]
    ticks: int
    overruns: int
    lateness_p50_ms: float
    lateness_p99_ms: float
    lateness_max_ms: float
    tick_p50_ms: float
    tick_p99_ms: float
    window: int


class StateOut(BaseModel):
    t_s: float
    loop: LoopName
    setpoint: PoseOut
    measured: PoseOut | None
    true: PoseOut | None
    probe_um: list[float] | None = Field(
        None, description="raw eddy-current gaps (µm) of probes 1-3, before the pose transform"
    )
    actuators: ActuatorsOut
    on_target: bool
    on_target_axes: OnTargetAxesOut
    moving: bool
    halted: bool
    fault: str | None
    connected: bool
    move_id: int
    owner: str | None
    tick: int
    loop_stats: LoopStatsOut


class StorageOut(BaseModel):
    ok: bool
    error: str | None = Field(None, description="why the last write failed, until one succeeds")
    lost_events: int = Field(0, description="event-log rows that could not be written")


class StageProcessOut(BaseModel):
    pid: int
    uptime_s: float
    ticks: int


class WebProcessOut(BaseModel):
    pid: int


class ProcessesOut(BaseModel):
    stage: StageProcessOut | None = Field(description="None while the stage process is away")
    web: WebProcessOut


class TwinActiveOut(BaseModel):
    signal: str = Field(description="the signal named (gauge_i or probes while still naming)")
    fault: str = Field(description="step, drift or gain")


class TwinHealthOut(BaseModel):
    """The digital twin's state and the alarms it holds (not yet re-armed)."""

    enabled: bool
    state: Literal["off", "calibrating", "monitoring"]
    active: list[TwinActiveOut]


class HealthOut(BaseModel):
    status: Literal["ok", "fault", "halted", "disconnected", "storage_error"]
    reason: str | None = Field(None, description="why not ok: the fault, the lost link, storage")
    storage: StorageOut
    stage: str | None = Field(description="the backend's kind: sim, gcs, ...")
    identity: str = Field("", description="the device's identity, e.g. a controller's *IDN?")
    version: str
    loop_running: bool
    clock: Literal["wall", "virtual"]
    t_s: float | None
    processes: ProcessesOut
    learned: dict[str, Any] = Field(
        default_factory=dict,
        description="what the device said of itself at connect: the commands and options it "
        "has, the features degraded and why, the servo state it was found in, its limits",
    )
    refusal: str = Field(
        "", description="why the console will not drive this device, and what to change on it"
    )
    twin: TwinHealthOut | None = Field(None, description="None while the stage process is away")


class ViolationOut(BaseModel):
    actuator: int = Field(description="1-based PZT number")
    limit: Literal["min", "max"]
    limit_um: float
    required_um: float


class CheckOut(BaseModel):
    reachable: bool
    pose: PoseOut
    targets_um: list[float] = Field(min_length=3, max_length=3)
    limiting: ViolationOut | None
    violations: list[ViolationOut]
    message: str


class MoveOut(BaseModel):
    move_id: int
    setpoint: PoseOut
    targets_um: list[float] = Field(min_length=3, max_length=3)
    waited: bool
    state: StateOut | None = Field(None, description="the state on target (with wait)")


class AckOut(BaseModel):
    ok: bool = True
    message: str = ""


class ServoOut(AckOut):
    servo_on: list[bool] = Field(min_length=3, max_length=3, description="PZT 1-3, read back")


class ErrorOut(BaseModel):
    detail: str
    error: str
    violations: list[ViolationOut] = []


Pair = Annotated[list[float], Field(min_length=2, max_length=2)]


class WorkspaceOut(BaseModel):
    gamma_urad: float
    stroke_min_um: float
    stroke_max_um: float
    x_um: Pair = Field(description="(min, max) over the whole workspace")
    y_um: Pair
    gamma_range_urad: Pair
    polygon_xy_um: list[Pair] = Field(
        description="reachable x-y polygon at gamma_urad, counter-clockwise; empty outside"
    )


class RunCreatedOut(BaseModel):
    id: int


class RunPointOut(BaseModel):
    """A point of a run: Table II's row for random_points; a measured pair (target_um,
    l_um, pose) for sweep and calibrate; a loop's step metrics for step."""

    model_config = ConfigDict(extra="allow")
    loop: str = Field(description="the series: open, closed, sweep, design or holdout")
    idx: int
    desired: PoseOut | None = None
    measured: PoseOut | None = None
    true: PoseOut | None = None
    abs_error: PoseOut | None = None
    true_abs_error: PoseOut | None = None
    settled: bool | None = None
    t_s: float | None = None


class RunSummaryOut(BaseModel):
    id: int
    kind: str
    status: Literal["running", "completed", "cancelled", "failed", "interrupted"]
    n: int | None = Field(description="random_points: points per loop mode")
    seed: int | None
    loop: Literal["open", "closed", "both"] | None
    params: dict[str, Any] = Field(description="the run's parameters as requested")
    source: str
    created_s: float
    finished_s: float | None
    message: str | None
    points_done: int


class RunOut(RunSummaryOut):
    points: list[RunPointOut]
    mean_abs_error: dict[str, PoseOut] = Field(description="per loop mode, measured")
    mean_true_abs_error: dict[str, PoseOut] = Field(description="per loop mode, true")
    paper_mean_abs_error: dict[str, PoseOut] = Field(description="the paper's Table III")
    result: dict[str, Any] | None = Field(description="the protocol's result once finished")
