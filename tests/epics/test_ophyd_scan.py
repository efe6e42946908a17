"""An ophyd-async epics ``Motor`` moves an axis of the stage inside a bluesky scan, against the
IOC over Channel Access (aioca, libca), as a beamline's scan would."""

from __future__ import annotations

import bluesky.plan_stubs as bps
import bluesky.plans as bp
import pytest
from bluesky import RunEngine
from bluesky.utils import FailedStatus
from ophyd_async.core import init_devices
from ophyd_async.epics.motor import Motor, MotorLimitsError

from server.stage_process.service import StageService
from tests.epics.conftest import PREFIX, START


def test_a_bluesky_scan_moves_the_x_record(at_start: StageService) -> None:
    RE = RunEngine(context_managers=[], call_returns_result=True)
    with init_devices():
        x = Motor(f"{PREFIX}X")
    documents: list[tuple[str, dict[str, object]]] = []
    positions = [START.x_um + d for d in (-1.0, 0.0, 1.0)]
    RE(bp.list_scan([], x, positions), lambda name, doc: documents.append((name, doc)))
    events = [doc for name, doc in documents if name == "event"]
    assert documents[0][0] == "start"
    assert len(events) == 3
    deadband = RE(bps.rd(x.deadband)).plan_result
    for event, target in zip(events, positions, strict=True):
        data = event["data"]
        assert isinstance(data, dict)
        assert abs(data[x.user_readback.name] - target) <= deadband  # read after DMOV 1
    assert at_start.console.snapshot().setpoint.x_um == pytest.approx(positions[-1])
    moves = [e for e in at_start.bus.since(0) if e.kind == "move"]
    assert moves[-1].source == f"epics:{PREFIX}"


def test_ophyd_async_refuses_a_target_beyond_the_records_limits(at_start: StageService) -> None:
    RE = RunEngine(context_managers=[], call_returns_result=True)
    with init_devices():
        y = Motor(f"{PREFIX}Y")
    high = RE(bps.rd(y.high_limit_travel)).plan_result
    with pytest.raises(FailedStatus) as refused:  # ophyd-async checks HLM before it puts
        RE(bps.mv(y, high + 1.0))
    assert isinstance(refused.value.__cause__, MotorLimitsError)
    assert at_start.console.snapshot().setpoint == START
