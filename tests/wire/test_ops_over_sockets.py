"""Every operation of the table, round-tripped over the real Unix sockets: the stage side's
server and the web side's link, both built from ``server.wire.ops``, agree on each one."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from server.common.errors import ControlError, LimitError
from server.common.events import EventBus
from server.common.run_specs import RandomPointsRunIn
from server.common.scan_specs import ScanIn
from server.common.snapshot import StateSnapshot
from server.common.twin_status import TwinStatus
from server.stage_process.service import StageService
from server.wire import ops
from server.wire.codec import Window
from server.wire.link import StageLink
from sim.types import Pose
from tests.console_fixtures import stage_behind_sockets

POSE = Pose(1.0, -1.0, -300.0)
Check = Callable[[Any], None]


def _is(kind: type | tuple[type, ...]) -> Check:
    def check(result: Any) -> None:
        assert isinstance(result, kind), result

    return check


def _servo(*servo_on: bool) -> Check:
    def check(result: Any) -> None:
        assert isinstance(result, ops.ServoResult), result
        assert result.servo_on == servo_on, result

    return check


def _columns(result: Any) -> None:
    names, rows = (result.names, result.rows) if isinstance(result, Window) else result
    assert names[0] == "t_s"
    assert rows.shape[1] == len(names)


# One call per operation, in an order that makes each meaningful (a move before its wait).
CALLS: list[tuple[ops.Op[Any, Any], Any, Check]] = [
    (ops.HELLO, ops.NoArgs(), lambda h: (_is(ops.Hello)(h), _is(str)(h.epoch))),
    (ops.PROCESS, ops.NoArgs(), lambda p: _is(int)(p["pid"])),
    (ops.SNAPSHOT, ops.NoArgs(), _is(StateSnapshot)),
    (ops.KINEMATICS, ops.NoArgs(), lambda k: _is(list)(k["jacobian"])),
    (ops.CLAIM_CONTROL, ops.ClaimArgs("alice"), lambda prev: _is(type(None))(prev)),
    (ops.CONTROL_HOLDER, ops.NoArgs(), lambda who: _is(str)(who)),
    (ops.MOVE, ops.MoveArgs(POSE, "alice"), _is(int)),
    (ops.WAIT_ON_TARGET, ops.WaitArgs(1, 5.0), lambda s: _is(bool)(s.on_target)),
    (ops.MOVE_TRACE, ops.MoveIdArgs(1), _columns),
    (ops.RECORDER_WINDOW, ops.WindowArgs(None, None, ["t_s", "measured_x_um"]), _columns),
    (ops.JOG, ops.JogArgs("x", 0.5, "alice"), lambda j: _is(ops.JogResult)(j)),
    (ops.SET_MODE, ops.ModeArgs("closed", "alice"), _is(type(None))),
    (ops.CONTROLLER_GET, ops.NoArgs(), lambda p: _is(float)(p["ki_per_s"])),
    (
        ops.CONTROLLER_SET,
        ops.ControllerSetArgs({"tolerance_x_um": 0.03}, "alice"),
        lambda p: _is(float)(p["tolerance_x_um"]),
    ),
    (ops.NOTE_REFUSAL, ops.RefusalArgs("alice", "a test's refusal", POSE), _is(type(None))),
    (ops.CONTROLLER_RECORD, ops.MoveIdArgs(1), None),  # the simulator keeps none: a refusal
    (ops.CALIBRATION_REVERT, ops.RevertArgs("eq5", "alice"), lambda r: _is(dict)(r["model"])),
    (ops.CALIBRATION_APPLY, ops.CalibrationArgs({}, "alice"), None),  # not a model: a refusal
    (ops.HALT, ops.Source("alice"), _is(type(None))),
    (ops.SET_SERVO, ops.ServoArgs((2,), False, "alice"), _servo(True, False, True)),
    (ops.SET_SERVO, ops.ServoArgs((2,), True, "alice"), _servo(True, True, True)),
    (ops.RESET, ops.Source("alice"), _is(type(None))),
    # A scan verified against another kinematics version is refused before anything moves.
    (ops.SCAN_START, ops.ScanStartArgs(ScanIn(line_rate_hz=10.0), "alice", 99), None),
    (ops.SCAN_STOP, ops.ScanStopArgs(1, "alice"), lambda stopped: _is(bool)(stopped)),
    (ops.SCAN_ACTIVE, ops.NoArgs(), _is(type(None))),
    (ops.TWIN, ops.TwinArgs(), lambda t: (_is(TwinStatus)(t), _is(bool)(t.enabled))),
    (ops.RUN_START, ops.RunStartArgs(RandomPointsRunIn(n=1, loop="open"), "alice"), _is(int)),
    (ops.RUN_ACTIVE, ops.NoArgs(), _is((int, type(None)))),
    (ops.RUN_CANCEL, ops.RunCancelArgs(1, "alice"), _is(bool)),
    (ops.RELEASE_CONTROL, ops.Source("alice"), lambda ok: _is(bool)(ok)),
]


@pytest.fixture
def sockets(tmp_path: Path) -> Iterator[tuple[StageService, Path]]:
    with stage_behind_sockets(tmp_path, "ops-") as stage:
        yield stage


def test_the_table_is_covered_here() -> None:
    covered = {op.name for op, _, _ in CALLS} | {ops.SUBSCRIBE.name}
    assert covered == set(ops.BY_NAME)


def test_every_operation_round_trips_over_the_sockets(
    sockets: tuple[StageService, Path],
) -> None:
    service, ipc_dir = sockets

    async def scenario() -> None:
        link = StageLink(ipc_dir, EventBus(None))
        await link.start()
        try:
            assert await link.wait_ready(10.0), link.down_reason
            for op, args, check in CALLS:
                if op is ops.HALT:
                    await link.halt(args.source)
                    result = None
                elif check is None:
                    with pytest.raises((ValueError, Exception)) as refused:
                        await link.call(op, args)
                    assert type(refused.value).__name__ in {e.__name__ for e in op.errors}
                    continue
                else:
                    result = await link.call(op, args)
                if check is not None:
                    check(result)
            ends_by = time.monotonic() + 20.0  # the run cancelled above ends after its point
            while await link.call(ops.RUN_ACTIVE, ops.NoArgs()) is not None:
                assert time.monotonic() < ends_by, "the cancelled run did not end"
                await asyncio.sleep(0.02)
            # A refusal keeps its class and its details across the wire.
            with pytest.raises(LimitError) as limit:
                await link.call(ops.MOVE, ops.MoveArgs(Pose(0.0, 0.0, 100.0), "alice"))
            assert limit.value.violations
            await link.call(ops.CLAIM_CONTROL, ops.ClaimArgs("alice"))
            with pytest.raises(ControlError):
                await link.call(ops.MOVE, ops.MoveArgs(POSE, "bob"))
            # The stream: snapshots keep coming, with this stage process's epoch.
            tick = link.snapshot().tick
            await asyncio.sleep(0.1)
            assert link.snapshot().tick > tick
            assert link.epoch == service.epoch
        finally:
            await link.stop()

    # Every call has its own deadline; this one bounds the whole, so that a hang fails here
    # with the await it stopped at in its traceback (it hung once in a loaded full run).
    asyncio.run(asyncio.wait_for(scenario(), 90.0))
