"""The stage side assembled: the real-time loop and what is administered beside it.

``build_console`` is the one builder: the stage process, a live CLI experiment and the
tests all make their loop with it, so each runs with the calibration and the tuning the
data directory holds. ``StageConsole`` is the stage side's face to the operations of
``server.wire.ops`` and to runs: requests (``admission``), control ownership
(``control``), the controller's parameters (``parameters``), the calibration
(``calibration``), and the loop's own pacing, halt and waits (``loop``). Building does no
I/O; ``connect`` opens the stage.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from server.common.calibrations import Version
from server.common.errors import FaultError
from server.common.events import EventBus
from server.common.settings import Settings
from server.common.snapshot import ClockName, StateSnapshot
from server.common.stage_info import ControllerRecord
from server.stage_process.admission import Requests
from server.stage_process.backends import RecordingStage, Stage
from server.stage_process.backends.registry import make_stage
from server.stage_process.calibration import Calibration
from server.stage_process.control import Control
from server.stage_process.loop import ControlLoop
from server.stage_process.parameters import Parameters
from sim.controller import Controller, ControllerConfig, LoopMode
from sim.kinematics import StageKinematics
from sim.types import FloatArray, Pose
from sim.workspace import Reachability


class StageConsole:
    """The loop and its administration; see the module docstring."""

    def __init__(self, loop: ControlLoop, data_dir: Path | None = None) -> None:
        """``data_dir`` keeps the tuning and the calibrations (None: neither is kept)."""
        self.loop = loop
        self.control = Control(loop.gate, loop.bus)
        self.requests = Requests(loop, self.control)
        self.parameters = Parameters(loop, self.control, data_dir and data_dir / "controller.json")
        self.calibration = Calibration(loop, data_dir and data_dir / "calibrations")

    def connect(self) -> bool:
        """Open the stage, then the saved tuning and calibration, then the setpoint where the
        device holds (computed with them); False while the device cannot be reached."""
        first = self.loop.open()
        self.parameters.load()
        self.calibration.load()
        if first is None:
            return False
        self.loop.attach(first)
        return True

    # --- the loop ---------------------------------------------------------------------

    @property
    def stage(self) -> Stage:
        return self.loop.stage

    @property
    def kinematics(self) -> StageKinematics:
        return self.loop.kinematics

    @property
    def bus(self) -> EventBus:
        return self.loop.bus

    @property
    def rate_hz(self) -> float:
        return self.loop.rate_hz

    @property
    def clock(self) -> ClockName:
        return self.loop.clock

    @property
    def running(self) -> bool:
        return self.loop.running

    def start(self) -> None:
        self.loop.start()

    def stop(self) -> None:
        self.loop.stop()

    def step(self) -> StateSnapshot:
        return self.loop.step()

    def advance(self, t_s: float) -> StateSnapshot:
        return self.loop.advance(t_s)

    def snapshot(self) -> StateSnapshot:
        return self.loop.snapshot()

    def check(self, pose: Pose) -> Reachability:
        return self.loop.check(pose)

    def halt(self, source: str) -> None:
        self.loop.halt(source)

    def wait_until(self, predicate: Callable[[StateSnapshot], bool], timeout_s: float) -> bool:
        return self.loop.wait_until(predicate, timeout_s)

    def wait_on_target(self, move_id: int, timeout_s: float) -> StateSnapshot:
        return self.loop.wait_on_target(move_id, timeout_s)

    def recorder_window(
        self, since_s: float | None, until_s: float | None, columns: list[str] | None
    ) -> tuple[list[str], FloatArray]:
        return self.loop.recorder_window(since_s, until_s, columns)

    def move_trace(self, move_id: int) -> tuple[list[str], FloatArray] | None:
        return self.loop.move_trace(move_id)

    # --- requests, control, parameters, calibration -------------------------------------

    def request_move(self, pose: Pose, source: str) -> int:
        return self.requests.move(pose, source)

    def request_jog(self, axis: str, step: float, source: str) -> tuple[Pose, int]:
        return self.requests.jog(axis, step, source)

    def set_mode(self, mode: LoopMode, source: str) -> None:
        self.requests.set_mode(mode, source)

    def reset(self, source: str) -> None:
        self.requests.reset(source)

    def set_servo(self, servo_on: dict[int, bool], source: str) -> tuple[bool, bool, bool]:
        return self.requests.set_servo(servo_on, source)

    def note_refusal(self, source: str, reason: str, pose: Pose) -> None:
        self.requests.note_refusal(source, reason, pose)

    @property
    def control_holder(self) -> str | None:
        return self.control.holder

    def claim_control(self, source: str, force: bool = False) -> str | None:
        return self.control.claim(source, force)

    def release_control(self, source: str) -> bool:
        return self.control.release(source)

    def reserve_for(self, owner: str, source: str) -> None:
        self.control.reserve_for(owner, source)

    def release(self, owner: str) -> None:
        self.control.end_reservation(owner)

    def controller_parameters(self) -> dict[str, Any]:
        return self.parameters.current()

    def configure_controller(self, changes: dict[str, Any], source: str) -> dict[str, Any]:
        return self.parameters.configure(changes, source)

    def apply_calibration(
        self, model_dict: Any, source: str, validation: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        return self.calibration.apply(model_dict, source, validation)

    def revert_calibration(self, version: Version, source: str) -> dict[str, Any]:
        return self.calibration.revert(version, source)

    def kinematics_model(self) -> dict[str, Any]:
        return self.calibration.in_force()

    # --- the controller's own record of a move (GCS: DRR?) --------------------------------

    def recording_stage(self) -> RecordingStage:
        """The stage as one that records moves itself; FaultError (409) when it keeps no
        record (the simulated stage: its console trace holds everything, at the loop rate)."""
        stage, info = self.loop.stage, self.loop.stage.info
        if info.controller_record_hz <= 0 or not isinstance(stage, RecordingStage):
            raise FaultError(
                f"the {info.kind} stage has no controller recorder of its own: a move's trace "
                "(GET /api/moves/{move_id}/trace) is the console's record, at the loop rate"
            )
        return stage

    def request_recorded_move(self, pose: Pose, source: str) -> int:
        """Arm first, then queue the move: the tick that sends the move's command finds the
        request waiting (at worst a tick earlier, whose command the record then starts at)."""
        stage = self.recording_stage()
        ticket = stage.arm_record()
        try:
            move_id = self.request_move(pose, source)
        except BaseException:
            stage.cancel_record(ticket)
            raise
        stage.bind_record(ticket, move_id, self.check(pose).l_um)
        return move_id

    def controller_record(self, move_id: int) -> ControllerRecord | None:
        return self.recording_stage().controller_record(move_id)


def build_console(settings: Settings, bus: EventBus, stage: Stage | None = None) -> StageConsole:
    """The stage ``settings`` names (or ``stage``), its controller and loop, administered
    from ``settings.data_dir``; not connected yet (``StageConsole.connect``)."""
    stage = make_stage(settings) if stage is None else stage
    config = ControllerConfig()  # the loop fits stroke and rate to the stage once connected
    loop = ControlLoop(
        stage,
        Controller(config),
        StageKinematics.from_jacobian(config.jacobian),
        bus,
        rate_hz=settings.loop_hz,
        clock=settings.clock,
        realtime=settings.realtime,
        start_halted=settings.start_halted,
    )
    return StageConsole(loop, settings.data_dir)
