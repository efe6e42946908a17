"""The ophyd-async device under a RunEngine against a real console: scans, grids, stop."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from typing import Any

import bluesky.plan_stubs as bps
import bluesky.plans as bp
import httpx
import pytest
from bluesky import RunEngine
from bluesky.run_engine import call_in_bluesky_event_loop
from bluesky.utils import FailedStatus
from ophyd_async.core import init_devices

from server.client import Client, RefusedError
from server.client.ophyd import LoopMode, Microstage

Docs = list[tuple[str, dict[str, Any]]]


class GatedTransport(httpx.AsyncHTTPTransport):
    """Real HTTP, except that waited moves are held until ``release`` (and all are counted)."""

    def __init__(self) -> None:
        super().__init__()
        self.moves: list[bytes] = []
        self.hold = False
        self.held = asyncio.Event()
        self.release = asyncio.Event()

    async def handle_async_request(self, request: httpx.Request) -> httpx.Response:
        if request.url.path == "/api/move":
            self.moves.append(request.content)
            if self.hold:
                self.held.set()
                await self.release.wait()
        return await super().handle_async_request(request)


@pytest.fixture
def engine() -> RunEngine:
    return RunEngine({}, context_managers=[])


@pytest.fixture
def docs(engine: RunEngine) -> Docs:
    collected: Docs = []
    engine.subscribe(lambda name, doc: collected.append((name, doc)))
    return collected


@pytest.fixture
def stage(live_url: str, engine: RunEngine) -> Iterator[Microstage]:
    with init_devices():
        stage = Microstage(live_url, client_name="pytest-ophyd")
    yield stage
    call_in_bluesky_event_loop(stage.close())


@pytest.fixture
def gated(live_url: str, engine: RunEngine) -> Iterator[tuple[Microstage, GatedTransport]]:
    """A device whose HTTP goes through a ``GatedTransport``."""
    transport = GatedTransport()
    with init_devices():
        stage = Microstage(live_url, transport=transport)
    yield stage, transport
    call_in_bluesky_event_loop(stage.close())


def _events(docs: Docs) -> list[dict[str, Any]]:
    return [doc["data"] for name, doc in docs if name == "event"]


def test_scan_reads_on_target_with_units_and_hints(
    engine: RunEngine, stage: Microstage, docs: Docs, live_url: str
) -> None:
    engine(bps.mv(stage.loop_mode, LoopMode.CLOSED))
    engine(bps.mv(stage.y, 1.0, stage.gamma, -382.0))
    engine(bp.scan([stage], stage.x, -4.0, 4.0, 5))
    events = _events(docs)
    assert [e["stage-x-setpoint"] for e in events] == [-4.0, -2.0, 0.0, 2.0, 4.0]
    for e in events:
        assert e["stage-x"] == pytest.approx(e["stage-x-setpoint"], abs=0.5)
        assert e["stage-y"] == pytest.approx(1.0, abs=0.5)
        assert e["stage-x-true"] == pytest.approx(e["stage-x-setpoint"], abs=0.5)
        assert e["stage-on_target"] is True
    keys = next(doc for name, doc in docs if name == "descriptor")["data_keys"]
    assert keys["stage-x"]["units"] == "um"
    assert keys["stage-gamma"]["units"] == "urad"
    assert keys["stage-x-setpoint"]["units"] == "um"
    assert set(stage.hints["fields"]) == {"stage-x", "stage-y", "stage-gamma"}
    with Client(live_url) as c:
        assert not c.state().halted  # the plan's closing stop() halts nothing at rest


def test_grid_scan_moves_both_axes_in_one_move(
    gated: tuple[Microstage, GatedTransport], engine: RunEngine, docs: Docs
) -> None:
    stage, transport = gated
    engine(bps.mv(stage.loop_mode, LoopMode.CLOSED, stage.gamma, -382.0))
    transport.moves.clear()
    engine(bp.grid_scan([stage], stage.x, -3.0, 3.0, 3, stage.y, -3.0, 3.0, 3))
    events = _events(docs)
    pairs = [(e["stage-x-setpoint"], e["stage-y-setpoint"]) for e in events]
    assert pairs == [(x, y) for x in (-3.0, 0.0, 3.0) for y in (-3.0, 0.0, 3.0)]
    for e in events:  # neither axis ever carried the other's stale value
        assert e["stage-x"] == pytest.approx(e["stage-x-setpoint"], abs=0.5)
        assert e["stage-y"] == pytest.approx(e["stage-y-setpoint"], abs=0.5)
    # x and y set together go as one move when they meet (test_commander.py); never more
    # than one move per axis set: 9 points, 3 of them setting both axes
    assert 9 <= len(transport.moves) <= 12


def test_locate_and_the_loop_mode_follow_the_console(
    engine: RunEngine, stage: Microstage, live_url: str
) -> None:
    engine(bps.mv(stage.x, 1.5, stage.gamma, -382.0))  # at rest (γ = 0) x-y moves are refused
    location = call_in_bluesky_event_loop(stage.x.locate())
    assert location["setpoint"] == 1.5
    assert location["readback"] == pytest.approx(1.5, abs=0.5)
    with Client(live_url) as c:
        c.set_loop("closed")  # from elsewhere: the stream brings it to the signal

    async def loop_mode_becomes_closed() -> None:
        async with asyncio.timeout(10.0):
            while await stage.loop_mode.get_value() != LoopMode.CLOSED:
                await asyncio.sleep(0.02)

    call_in_bluesky_event_loop(loop_mode_becomes_closed())
    config = call_in_bluesky_event_loop(stage.read_configuration())
    assert config["stage-loop_mode"]["value"] == LoopMode.CLOSED


def test_a_refused_move_fails_the_plan_with_its_violations(
    engine: RunEngine, stage: Microstage, live_url: str
) -> None:
    with pytest.raises(FailedStatus) as info:
        engine(bps.mv(stage.x, 30.0))
    cause = info.value.__cause__
    assert isinstance(cause, RefusedError)
    assert cause.violations
    with Client(live_url) as c:
        assert not c.state().halted


def test_stop_during_a_move_halts_the_stage(
    gated: tuple[Microstage, GatedTransport], engine: RunEngine, live_url: str
) -> None:
    stage, transport = gated
    engine(bps.mv(stage.gamma, -382.0))

    async def stop_mid_move() -> None:
        transport.hold = True
        status = stage.x.set(2.0)
        async with asyncio.timeout(10.0):
            await transport.held.wait()  # the move is on its way to the console
        await stage.x.stop()
        transport.release.set()
        with pytest.raises(RuntimeError, match="stopped"):
            await status

    call_in_bluesky_event_loop(stop_mid_move())
    with Client(live_url) as c:
        assert c.state().halted
        with pytest.raises(RefusedError, match="halted"):
            c.move(1.0, 0.0, -300.0)
    transport.hold = False
    call_in_bluesky_event_loop(stage.reset())
    engine(bps.mv(stage.x, 1.0))
    assert call_in_bluesky_event_loop(stage.x.locate())["setpoint"] == 1.0
