"""The stage process's handler of every operation in ``server.wire.ops``.

Each method handles one operation (``handles``), typed by the table: its arguments in, its
result out, its refusals raised. ``server.wire.serve.Dispatcher`` binds them, over the Unix
sockets or, in one process, directly.
"""

from __future__ import annotations

from typing import Any

from server.common.snapshot import StateSnapshot
from server.common.stage_info import ControllerRecord
from server.common.twin_status import TwinStatus
from server.stage_process.service import StageService
from server.wire import ops
from server.wire.codec import Columns, Window
from server.wire.serve import handles


class StageEndpoint:
    """The operations on ``service``; see the module docstring."""

    def __init__(self, service: StageService) -> None:
        self._service = service

    @handles(ops.HELLO)
    def hello(self, a: ops.NoArgs) -> ops.Hello:
        console = self._service.console
        return ops.Hello(
            process=self._service.process_info(),
            info=console.stage.info,
            kinematics=console.kinematics_model(),
            rate_hz=console.rate_hz,
            clock=console.clock,
            epoch=self._service.epoch,
        )

    @handles(ops.PROCESS)
    def process(self, a: ops.NoArgs) -> dict[str, Any]:
        return self._service.process_info()

    @handles(ops.SNAPSHOT)
    def snapshot(self, a: ops.NoArgs) -> StateSnapshot:
        return self._service.console.snapshot()

    @handles(ops.KINEMATICS)
    def kinematics(self, a: ops.NoArgs) -> dict[str, Any]:
        return self._service.console.kinematics_model()

    @handles(ops.MOVE)
    def move(self, a: ops.MoveArgs) -> int:
        console = self._service.console
        if a.controller_record:
            return console.request_recorded_move(a.pose, a.source)
        return console.request_move(a.pose, a.source)

    @handles(ops.JOG)
    def jog(self, a: ops.JogArgs) -> ops.JogResult:
        pose, move_id = self._service.console.request_jog(a.axis, a.step, a.source)
        return ops.JogResult(pose, move_id)

    @handles(ops.SET_MODE)
    def set_mode(self, a: ops.ModeArgs) -> None:
        self._service.console.set_mode(a.mode, a.source)

    @handles(ops.RESET)
    def reset(self, a: ops.Source) -> None:
        self._service.console.reset(a.source)

    @handles(ops.SET_SERVO)
    def set_servo(self, a: ops.ServoArgs) -> ops.ServoResult:
        wanted = {pzt - 1: a.on for pzt in a.pzts}
        return ops.ServoResult(self._service.console.set_servo(wanted, a.source))

    @handles(ops.HALT)
    def halt(self, a: ops.Source) -> None:
        self._service.console.halt(a.source)

    @handles(ops.WAIT_ON_TARGET)
    def wait_on_target(self, a: ops.WaitArgs) -> StateSnapshot:
        return self._service.console.wait_on_target(a.move_id, a.timeout_s)

    @handles(ops.RUN_START)
    def run_start(self, a: ops.RunStartArgs) -> int:
        return self._service.runs.start(a.spec, a.source)

    @handles(ops.RUN_CANCEL)
    def run_cancel(self, a: ops.RunCancelArgs) -> bool:
        return self._service.runs.cancel(a.run_id, a.source)

    @handles(ops.RUN_ACTIVE)
    def run_active(self, a: ops.NoArgs) -> int | None:
        return self._service.runs.active_id

    @handles(ops.CONTROL_HOLDER)
    def control_holder(self, a: ops.NoArgs) -> str | None:
        return self._service.console.control_holder

    @handles(ops.CLAIM_CONTROL)
    def claim_control(self, a: ops.ClaimArgs) -> str | None:
        return self._service.console.claim_control(a.source, a.force)

    @handles(ops.RELEASE_CONTROL)
    def release_control(self, a: ops.Source) -> bool:
        return self._service.console.release_control(a.source)

    @handles(ops.NOTE_REFUSAL)
    def note_refusal(self, a: ops.RefusalArgs) -> None:
        self._service.console.note_refusal(a.source, a.reason, a.pose)

    @handles(ops.CONTROLLER_GET)
    def controller_get(self, a: ops.NoArgs) -> dict[str, Any]:
        return self._service.console.controller_parameters()

    @handles(ops.CONTROLLER_SET)
    def controller_set(self, a: ops.ControllerSetArgs) -> dict[str, Any]:
        return self._service.console.configure_controller(dict(a.changes), a.source)

    @handles(ops.RECORDER_WINDOW)
    def recorder_window(self, a: ops.WindowArgs) -> Window:
        max_rows = min(max(a.max_rows, 1), ops.WINDOW_MAX_ROWS)  # whatever the web side asks
        recorder = self._service.console.loop.recorder
        names, rows, every = recorder.window(a.since_s, a.until_s, a.columns, max_rows)
        return Window(names, rows, every)

    @handles(ops.MOVE_TRACE)
    def move_trace(self, a: ops.MoveIdArgs) -> Columns | None:
        return self._service.console.move_trace(a.move_id)

    @handles(ops.CONTROLLER_RECORD)
    def controller_record(self, a: ops.MoveIdArgs) -> ControllerRecord | None:
        return self._service.console.controller_record(a.move_id)

    @handles(ops.CALIBRATION_APPLY)
    def calibration_apply(self, a: ops.CalibrationArgs) -> dict[str, Any]:
        return self._service.console.apply_calibration(a.model, a.source, a.validation)

    @handles(ops.CALIBRATION_REVERT)
    def calibration_revert(self, a: ops.RevertArgs) -> dict[str, Any]:
        return self._service.console.revert_calibration(a.version, a.source)

    @handles(ops.SCAN_START)
    def scan_start(self, a: ops.ScanStartArgs) -> int:
        return self._service.scans.start(a.scan, a.source, a.kinematics_version)

    @handles(ops.SCAN_STOP)
    def scan_stop(self, a: ops.ScanStopArgs) -> bool:
        return self._service.scans.stop(a.scan_id, a.source)

    @handles(ops.SCAN_ACTIVE)
    def scan_active(self, a: ops.NoArgs) -> int | None:
        return self._service.scans.active_id

    @handles(ops.TWIN)
    def twin(self, a: ops.TwinArgs) -> TwinStatus:
        return self._service.twin_status(a.since_s)
