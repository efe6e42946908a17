"""What the web side calls on the control loop, wherever the loop runs.

``server.loop.ControlLoop`` (in this process, on a virtual clock in tests) and
``server.stage_link.StageLink`` (the stage process, across ``server.ipc``) both provide it,
so routes, the websocket fan-out and the 3D view never know which one they have.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Literal, Protocol, runtime_checkable

from server.calibrations import Version
from server.snapshot import ClockName, StateSnapshot
from server.stages import ControllerRecord, FaultError, RecordingStage, StageInfo
from sim.controller import LoopMode
from sim.kinematics import StageKinematics
from sim.types import FloatArray, Pose
from sim.workspace import Reachability

if TYPE_CHECKING:
    from server.runs import RunParams

Axis = Literal["x", "y", "gamma"]


class HasInfo(Protocol):
    @property
    def info(self) -> StageInfo: ...


class LoopApi(Protocol):
    @property
    def stage(self) -> HasInfo: ...

    @property
    def kinematics(self) -> StageKinematics: ...

    @property
    def running(self) -> bool: ...

    @property
    def clock(self) -> ClockName: ...

    @property
    def rate_hz(self) -> float: ...

    def snapshot(self) -> StateSnapshot: ...

    def check(self, pose: Pose) -> Reachability: ...

    def request_move(self, pose: Pose, source: str) -> int: ...

    def request_jog(self, axis: Axis, step: float, source: str) -> tuple[Pose, int]: ...

    def set_mode(self, mode: LoopMode, source: str) -> None: ...

    def halt(self, source: str) -> None: ...

    def reset(self, source: str) -> None: ...

    def wait_on_target(self, move_id: int, timeout_s: float) -> StateSnapshot: ...

    @property
    def control_holder(self) -> str | None: ...

    def claim_control(self, source: str, force: bool = False) -> str | None: ...

    def release_control(self, source: str) -> bool: ...

    def note_refusal(self, source: str, reason: str, pose: Pose) -> None: ...

    def controller_parameters(self) -> dict[str, Any]: ...

    def recorder_window(
        self, since_s: float | None, until_s: float | None, columns: list[str] | None
    ) -> tuple[list[str], FloatArray]: ...

    def move_trace(self, move_id: int) -> tuple[list[str], FloatArray] | None: ...

    def configure_controller(self, changes: dict[str, Any], source: str) -> dict[str, Any]: ...

    def apply_calibration(
        self, model_dict: Any, source: str, validation: dict[str, Any] | None = None
    ) -> dict[str, Any]: ...

    def revert_calibration(self, version: Version, source: str) -> dict[str, Any]: ...

    def wait_until(self, predicate: Callable[[StateSnapshot], bool], timeout_s: float) -> bool: ...


class RunsApi(Protocol):
    """Run sequencing (``server.runs.RunManager``, or the stage process's through the link)."""

    @property
    def active_id(self) -> int | None: ...

    def start(self, params: RunParams, source: str) -> int: ...

    def cancel(self, run_id: int, source: str) -> bool: ...

    def stop(self, timeout_s: float = 5.0) -> None: ...


@runtime_checkable
class ControllerRecords(Protocol):
    """Moves that ask for the controller's own record of them, and those records.

    ``StageLink`` provides it across the process boundary; ``LocalRecords`` on a loop in
    this process (the stage process's ops, single-process consoles, tests)."""

    def request_recorded_move(self, pose: Pose, source: str) -> int: ...

    def controller_record(self, move_id: int) -> ControllerRecord | None: ...


class LocalRecords:
    """``ControllerRecords`` over a loop whose stage is a ``RecordingStage`` here."""

    def __init__(self, loop: LoopApi, stage: RecordingStage) -> None:
        self._loop = loop
        self._stage = stage

    def request_recorded_move(self, pose: Pose, source: str) -> int:
        """Arm first, then queue the move: the tick that sends the move's command finds the
        request waiting (at worst a tick earlier, whose command the record then starts at)."""
        ticket = self._stage.arm_record()
        try:
            move_id = self._loop.request_move(pose, source)
        except BaseException:
            self._stage.cancel_record(ticket)
            raise
        self._stage.bind_record(ticket, move_id, self._loop.check(pose).l_um)
        return move_id

    def controller_record(self, move_id: int) -> ControllerRecord | None:
        return self._stage.controller_record(move_id)


def controller_records(loop: LoopApi) -> ControllerRecords:
    """The loop's controller records; FaultError (409) when its stage keeps none (the
    simulated stage: its console trace already holds everything it knows, at the loop rate)."""
    info = loop.stage.info
    if info.controller_record_hz <= 0:
        raise FaultError(
            f"the {info.kind} stage has no controller recorder of its own: a move's trace "
            "(GET /api/moves/{move_id}/trace) is the console's record, at the loop rate"
        )
    if isinstance(loop, ControllerRecords):
        return loop
    stage = loop.stage
    if not isinstance(stage, RecordingStage):
        raise FaultError(f"the {info.kind} stage does not offer its controller's record here")
    return LocalRecords(loop, stage)
