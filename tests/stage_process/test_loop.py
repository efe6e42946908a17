"""The control loop on its own: stepping, faults, the request gate, the thread and shutdown."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from server.common.errors import DeviceError, FaultError, LimitError, NotConnectedError
from server.common.events import EventBus
from server.stage_process.backends import Stage
from server.stage_process.backends.sim import SimStage
from server.stage_process.console import StageConsole
from server.stage_process.loop import ControlLoop
from sim.controller import Controller, ControllerConfig
from sim.kinematics import StageKinematics
from sim.types import Actuators, Pose
from tests.stage_process.stage_doubles import Erring, Flaky, Unplugged, Wrapped

POSE = Pose(1.0, -1.0, -300.0)
# Open loop is as good as the Jacobian: Table III's errors are ~0.15 µm, 0.1 µm, 5.5 µrad.
OPEN_LOOP_TOL = np.array([0.5, 0.5, 15.0])


def assert_near(actual: tuple[float, ...], expected: tuple[float, ...], tol: np.ndarray) -> None:
    err = np.abs(np.subtract(actual, expected))
    assert np.all(err <= tol), f"|{actual} - {expected}| = {err} > {tol}"


def make_loop(stage: Stage | None = None, clock: str = "virtual") -> StageConsole:
    stage = stage if stage is not None else SimStage(seed=1)
    config = ControllerConfig(stroke=stage.info.stroke)
    loop = ControlLoop(
        stage,
        Controller(config),
        StageKinematics.from_jacobian(config.jacobian),
        EventBus(None),
        rate_hz=1000.0,
        clock=clock,  # type: ignore[arg-type]
    )
    loop.supervisor.backoff_s = (0.01, 0.05)
    console = StageConsole(loop)
    console.connect()
    return console


def wait_connected(loop: StageConsole, timeout_s: float = 5.0) -> None:
    """The reconnector runs on the wall clock, off the tick path: wait for it by condition."""
    deadline = time.monotonic() + timeout_s
    while not loop.step().connected:
        assert time.monotonic() < deadline, "the supervisor did not reconnect"
        time.sleep(0.005)


def test_step_advances_the_stage_by_one_period() -> None:
    loop = make_loop()
    snaps = [loop.step() for _ in range(5)]
    assert [s.tick for s in snaps] == [1, 2, 3, 4, 5]
    assert_allclose([s.t_s for s in snaps], [0.001, 0.002, 0.003, 0.004, 0.005])
    assert snaps[-1] is loop.snapshot()


def test_move_is_applied_on_the_next_tick_and_settles() -> None:
    loop = make_loop()
    move_id = loop.request_move(POSE, "test")
    assert loop.snapshot().move_id == 0
    snap = loop.wait_on_target(move_id, timeout_s=1.0)
    assert snap.move_id == move_id
    assert snap.on_target
    assert snap.t_s < 1.0
    assert snap.true is not None
    assert_near(snap.true, POSE, OPEN_LOOP_TOL)


def test_unreachable_refused_before_anything_is_queued() -> None:
    loop = make_loop()
    with pytest.raises(LimitError) as info:
        loop.request_move(Pose(0.0, 0.0, 100.0), "test")
    assert info.value.violations
    assert "PZT" in str(info.value)
    assert loop.advance(0.01).setpoint == (0.0, 0.0, 0.0)


@pytest.mark.parametrize(
    ("error", "refusal"),
    [(RuntimeError("bad reply"), FaultError), (NotConnectedError("cable"), NotConnectedError)],
)
def test_exception_in_a_tick_faults_halts_and_refuses_motion(
    error: Exception, refusal: type[Exception]
) -> None:
    stage = Flaky(SimStage(seed=3))
    loop = make_loop(stage)
    loop.request_move(POSE, "test")
    loop.advance(0.02)
    stage.fail_with = error
    snap = loop.step()
    assert snap.fault is not None
    assert type(error).__name__ in snap.fault
    assert not snap.moving
    if refusal is FaultError:
        assert stage.halts == 1  # the stage was told to hold
    with pytest.raises(refusal):
        loop.request_move(Pose(0.0, 0.0, -200.0), "test")
    t_faulted = snap.t_s
    assert loop.advance(0.01).t_s == t_faulted  # a faulted loop no longer drives the stage
    stage.fail_with = None
    wait_connected(loop)
    loop.reset("test")
    snap = loop.advance(0.01)
    assert snap.fault is None
    assert snap.t_s > t_faulted
    loop.request_move(Pose(0.0, 0.0, -200.0), "test")  # accepted again


def test_fault_is_published_as_an_event() -> None:
    stage = Flaky(SimStage(seed=3))
    loop = make_loop(stage)
    stage.fail_with = ZeroDivisionError("oops")
    loop.step()
    kinds = [e.kind for e in loop.bus.since(0)]
    assert "fault" in kinds


def test_a_run_holds_the_stage_and_others_are_refused() -> None:
    loop = make_loop()
    loop.reserve_for("run:1", "test")
    with pytest.raises(FaultError, match="held by run:1"):
        loop.request_move(POSE, "rest:someone")
    loop.request_move(POSE, "run:1")
    loop.halt("rest:someone")  # a halt is always accepted, even from others
    with pytest.raises(FaultError):
        loop.request_move(POSE, "run:1")
    loop.release("run:1")


def test_reset_keeps_the_loop_mode_and_the_position() -> None:
    loop = make_loop()
    loop.set_mode("closed", "test")
    loop.wait_on_target(loop.request_move(POSE, "test"), 1.0)
    loop.halt("test")
    loop.advance(0.01)
    loop.reset("test")
    snap = loop.advance(0.05)
    assert snap.mode == "closed"
    assert_near(snap.setpoint, POSE, OPEN_LOOP_TOL)
    assert snap.true is not None
    assert_near(snap.true, POSE, OPEN_LOOP_TOL)


def test_thread_paces_ticks_to_the_wall_clock_and_stops_cleanly() -> None:
    stage = Flaky(SimStage(seed=3))
    loop = make_loop(stage, clock="wall")
    loop.start()
    try:
        t0 = time.perf_counter()
        time.sleep(0.3)
        snap = loop.snapshot()
        elapsed = time.perf_counter() - t0
    finally:
        loop.stop()
    assert not loop.running
    assert not any(t.name == "control-loop" for t in threading.enumerate())
    # Fixed deadlines: the tick count follows the wall clock (missed deadlines are counted).
    assert snap.tick + snap.stats.overruns == pytest.approx(elapsed * 1000, rel=0.2)
    assert snap.t_s == pytest.approx(elapsed, rel=0.2)
    assert snap.stats.window > 0
    with pytest.raises(NotConnectedError):  # closed, holding its targets
        stage.exchange(None, 0.001)


def test_wait_on_the_wall_clock_uses_the_thread() -> None:
    loop = make_loop(clock="wall")
    loop.start()
    try:
        snap = loop.wait_on_target(loop.request_move(POSE, "test"), timeout_s=3.0)
    finally:
        loop.stop()
    assert snap.on_target


def test_a_move_right_after_a_reset_is_not_reported_halted_by_a_stale_snapshot() -> None:
    """The reset and the move are queued; until a tick drains them the published snapshot
    still shows the halt. The wait must look past it, not answer "halted during move"."""
    loop = make_loop(clock="wall")  # not started: this thread is the loop, and is slow
    loop.halt("test")
    assert loop.step().halted
    loop.reset("test")
    move_id = loop.request_move(POSE, "test")
    assert loop.snapshot().halted  # the stale snapshot the wait starts from
    snap = _wait_stepping_by_hand(loop, move_id)
    assert not isinstance(snap, Exception), snap
    assert snap.move_id == move_id  # type: ignore[attr-defined]
    assert snap.on_target  # type: ignore[attr-defined]


def test_a_halt_during_the_wait_is_still_reported() -> None:
    loop = make_loop(clock="wall")
    move_id = loop.request_move(POSE, "test")

    def halt_one_tick_in() -> None:  # the move is not on target yet
        loop.step()
        loop.halt("test")

    outcome = _wait_stepping_by_hand(loop, move_id, halt_one_tick_in)
    assert isinstance(outcome, FaultError)
    assert "halted during move" in str(outcome)


def _wait_stepping_by_hand(
    loop: ControlLoop, move_id: int, meanwhile: Callable[[], None] = lambda: None
) -> object:
    """``wait_on_target``'s snapshot or error, waited for on another thread while this one
    runs ``meanwhile`` and then steps the (not started) wall-clock loop until it returns."""
    outcome: list[object] = []

    def wait() -> None:
        try:
            outcome.append(loop.wait_on_target(move_id, 5.0))
        except Exception as exc:
            outcome.append(exc)

    waiter = threading.Thread(target=wait)
    waiter.start()
    meanwhile()
    while waiter.is_alive():
        loop.step()
    return outcome[0]


def test_starts_disconnected_refuses_with_503_reconnects_by_itself_then_resets() -> None:
    stage = Unplugged(SimStage(seed=2))
    loop = make_loop(stage)
    snap = loop.step()
    assert not snap.connected
    assert snap.fault is not None
    with pytest.raises(NotConnectedError) as info:
        loop.request_move(POSE, "test")
    assert info.value.status_code == 503
    stage.plugged = True
    wait_connected(loop)
    assert loop.snapshot().halted  # back, but halted until an operator resets
    with pytest.raises(FaultError):
        loop.request_move(POSE, "test")
    loop.reset("test")
    snap = loop.advance(0.01)
    assert snap.connected
    assert snap.fault is None
    loop.wait_on_target(loop.request_move(POSE, "test"), 1.0)


def test_a_device_error_faults_with_its_code_and_text() -> None:
    stage = Erring(SimStage(seed=4))
    loop = make_loop(stage)
    loop.advance(0.01)
    stage.error = DeviceError(302, "Voltage out of limits", "MOV")
    snap = loop.step()
    assert snap.fault is not None
    assert "302" in snap.fault
    assert "Voltage out of limits" in snap.fault
    with pytest.raises(FaultError):
        loop.request_move(POSE, "test")


def test_the_packed_exchange_records_what_the_readings_path_records() -> None:
    """The per-tick path's vectors (SimStage.exchange_packed) change nothing: the same
    seed driven through Readings gives the same rows, to the bit, and equal snapshots,
    through a move, a mode switch, a halt and a reset."""
    fast, slow = make_loop(SimStage(seed=1)), make_loop(Wrapped(SimStage(seed=1)))
    assert fast.loop._packed is not None
    assert slow.loop._packed is None
    for loop in (fast, slow):
        loop.set_mode("closed", "test")
        loop.wait_on_target(loop.request_move(POSE, "test"), 1.0)
        loop.halt("test")
        loop.advance(0.01)
        loop.reset("test")
        loop.request_move(Pose(0.0, 0.0, -200.0), "test")
        loop.advance(0.3)
    a, b = fast.recorder_window(None, None, None)[1], slow.recorder_window(None, None, None)[1]
    assert a.shape == b.shape
    assert a.shape[0] > 300
    assert np.array_equal(a, b, equal_nan=True)
    a_snap, b_snap = fast.snapshot(), slow.snapshot()
    assert replace(a_snap, stats=b_snap.stats) == b_snap  # all but the timing of the ticks


def test_a_snapshot_is_decoded_once_and_reads_the_same_in_every_thread() -> None:
    loop = make_loop()
    loop.request_move(POSE, "test")
    snap = loop.advance(0.05)
    later = loop.advance(0.05)  # the loop's buffers moved on; the snapshot kept its own copy
    seen: list[tuple[object, ...]] = []

    def read() -> None:
        seen.append((snap.t_s, snap.tick, snap.setpoint, snap.true, snap.target_um, snap.stats))

    threads = [threading.Thread(target=read) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(seen)) == 1
    assert seen[0][0] == pytest.approx(0.05)
    assert seen[0][1] == 50
    assert later.tick == 100
    assert later.t_s > snap.t_s
    copy = replace(snap)  # a plain copy of every field compares, hashes and reads the same
    assert copy == snap
    assert snap == copy
    assert hash(copy) == hash(snap)
    assert replace(snap, tick=7) != snap
    assert snap.on_target
    assert not snap.moving
    assert snap.measured is not None


def test_replacing_the_simulated_probe_errors_reaches_the_compiled_reading() -> None:
    from sim.probes import ProbeErrors

    plain, offset = SimStage(seed=5), SimStage(seed=5)
    offset.probe_errors = ProbeErrors(offset_um=(1.5, 0.0, -0.5))
    for stage in (plain, offset):
        stage.connect()
    a = plain.exchange(Actuators(5.0, 5.0, 5.0), 1e-3).probe_um
    b = offset.exchange(Actuators(5.0, 5.0, 5.0), 1e-3).probe_um
    assert a is not None
    assert b is not None
    assert_allclose(np.subtract(b, a), (1.5, 0.0, -0.5), atol=1e-9)
