"""The control loop: one thread that steps the controller and the Stage on fixed deadlines.

``step()`` is public, never sleeps, and is what tests call. Requests from other threads
(REST handlers, the 3D view, a run) are validated synchronously in the caller's thread
under a small lock, then queued; the loop applies them at the start of its next tick. The
state leaves as a frozen ``StateSnapshot`` replaced atomically. An exception in a tick
halts the stage and records a fault that refuses motion until ``reset``; it is logged,
never swallowed.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable
from typing import Literal

import numpy as np

from server.events import EventBus
from server.identity import holder_of
from server.loop_state import RUN_PREFIX, Command, ControlError, Gate, Halt, Move, Reset, SetMode
from server.snapshot import ClockName, LatencyRing, LoopStats, StateSnapshot
from server.stages import FaultError, NotConnectedError, Readings, SettleTimeoutError, Stage
from sim.controller import Controller, ControllerOutput, LoopMode
from sim.linear import LinearKinematics
from sim.types import Actuators, Pose
from sim.workspace import Reachability

log = logging.getLogger(__name__)

Axis = Literal["x", "y", "gamma"]
_STATS_EVERY = 100  # ticks between percentile updates: np.percentile is not free


class ControlLoop:
    """Owns the controller and the stage; see the module docstring for the threading."""

    def __init__(
        self,
        stage: Stage,
        controller: Controller,
        kinematics: LinearKinematics,
        bus: EventBus,
        rate_hz: float = 1000.0,
        clock: ClockName = "wall",
        realtime: bool = False,
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError("require rate_hz > 0")
        self.stage = stage
        self.bus = bus
        self.rate_hz = rate_hz
        self.clock: ClockName = clock
        self.realtime = realtime
        self._ctl = controller
        self.kinematics = kinematics
        self._period_s = 1.0 / rate_hz
        self._queue: queue.SimpleQueue[Command] = queue.SimpleQueue()
        self._step_lock = threading.Lock()
        self._tick_cond = threading.Condition()
        self._gate = Gate(controller.setpoint)
        self._ring = LatencyRing()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        # Loop-thread state (touched only inside step(), under _step_lock).
        self._out: ControllerOutput | None = None
        self._fault: str | None = None
        self._connected = True
        try:
            self._readings: Readings = stage.connect()
        except NotConnectedError as exc:  # serve anyway: 503 until a reset reconnects
            self._readings = _NO_READINGS
            self._on_fault(exc)
        self._halted = False
        self._hold_um = self._clip(self._readings.strain_um)
        self._applied_move = 0
        self._ticks = 0
        self._overruns = 0
        self._periods = 1  # periods of time the next tick covers (more after an overrun)
        self._lateness_s = 0.0
        self._percentiles = self._ring.summary()
        self._snapshot = self._make_snapshot()

    # --- the thread -------------------------------------------------------------

    def start(self) -> None:
        """Start pacing ticks to the wall clock; in virtual-clock mode nothing runs by itself."""
        if self.clock == "virtual" or self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="control-loop", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Join the thread, then leave the stage halted and closed."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            if self._thread.is_alive():
                log.error("control loop thread did not stop within 5 s")
            self._thread = None
        with self._step_lock:
            try:
                self.stage.halt()
            except Exception:
                log.exception("halting the stage at shutdown failed")
            try:
                self.stage.close()
            except Exception:  # shutdown goes on: the store must still be closed
                log.exception("closing the stage failed")

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        if self.realtime:
            _raise_priority()
        period = self._period_s
        deadline = time.perf_counter() + period
        while not self._stop.is_set():
            now = time.perf_counter()
            if now < deadline:
                time.sleep(deadline - now)
            start = time.perf_counter()
            late = start - deadline
            missed = int(late // period)
            self._lateness_s = late
            if missed > 0:  # keep the fixed grid: skip the deadlines already gone
                self._overruns += missed
                deadline += missed * period
            self._periods = 1 + max(missed, 0)
            self.step()
            deadline += period

    # --- one tick -----------------------------------------------------------------

    def step(self) -> StateSnapshot:
        """One tick: apply queued commands, update the controller, exchange with the stage."""
        with self._step_lock:
            t0 = time.perf_counter()
            dt_s = self._periods * self._period_s
            self._periods = 1
            try:
                self._drain()
                if self._fault is None:
                    self._tick(dt_s)
            except Exception as exc:
                self._on_fault(exc)
            self._ticks += 1
            late = self._lateness_s if self.clock == "wall" else 0.0
            self._ring.add(late, time.perf_counter() - t0)
            if self._ticks % _STATS_EVERY == 0:
                self._percentiles = self._ring.summary()
            snap = self._snapshot = self._make_snapshot()
        with self._tick_cond:
            self._tick_cond.notify_all()
        return snap

    def advance(self, t_s: float) -> StateSnapshot:
        """Step for ``t_s`` of loop time (virtual clock: as fast as the CPU allows)."""
        snap = self._snapshot
        for _ in range(max(1, round(t_s * self.rate_hz))):
            snap = self.step()
        return snap

    def _tick(self, dt_s: float) -> None:
        r = self._readings
        if self._halted:
            self._readings = self.stage.exchange(self._hold_um, dt_s)
            return
        out = self._ctl.update(r.strain_um, r.sensor_pose, dt_s)
        self._readings = self.stage.exchange(Actuators(*out.targets_um), dt_s)
        self._out = out

    def _drain(self) -> None:
        while True:
            try:
                cmd = self._queue.get_nowait()
            except queue.Empty:
                return
            self._apply(cmd)

    def _apply(self, cmd: Command) -> None:
        if isinstance(cmd, Halt):
            self._halted = True
            self._out = None
            self._readings = self.stage.halt()
            self._hold_um = self._clip(self._readings.strain_um)
        elif isinstance(cmd, Reset):
            self._reset(cmd.pose)
        elif isinstance(cmd, SetMode):
            self._ctl.set_mode(cmd.mode)
        elif not (self._halted or self._fault):  # a move queued just before a halt is dropped
            self._ctl.set_setpoint(cmd.pose)
            self._applied_move = cmd.move_id

    def _reset(self, here: Pose) -> None:
        """Clear fault and halt, and take the current position as the setpoint: nothing jumps."""
        if not self._connected:
            self._readings = self.stage.connect()
            self._connected = True
        self._fault = None
        self._halted = False
        self._out = None
        mode = self._ctl.mode
        self._ctl.reset()  # clears the integrators, and the mode, which the operator chose
        self._ctl.set_mode(mode)
        self._ctl.set_setpoint(here)

    def _on_fault(self, exc: BaseException) -> None:
        log.error("control loop fault: %r", exc, exc_info=exc)
        message = f"{type(exc).__name__}: {exc}"
        self._fault = message
        self._out = None
        if isinstance(exc, NotConnectedError):
            self._connected = False
        else:
            try:
                self._readings = self.stage.halt()
            except Exception:
                log.exception("halting the stage after a fault failed too")
        self._gate.set_fault(message, connected=self._connected)
        self.bus.publish("fault", "loop", message=message)

    # --- helpers ------------------------------------------------------------------

    def _clip(self, l_um: tuple[float, float, float]) -> Actuators:
        s = self.stage.info.stroke
        lo, hi = s.min_um, s.max_um
        return Actuators(*(min(max(v, lo), hi) for v in l_um))

    def hold_pose(self, strain_um: tuple[float, float, float]) -> Pose:
        """The pose the feed-forward puts at these extensions, clipped into the stroke."""
        v = self.kinematics.forward(np.asarray(self._clip(strain_um)))
        return Pose(float(v[0]), float(v[1]), float(v[2]))

    def _make_stats(self) -> LoopStats:
        lp50, lp99, lmax, dp50, dp99, k = self._percentiles
        return LoopStats(
            self.rate_hz, self.clock, self._ticks, self._overruns, lp50, lp99, lmax, dp50, dp99, k
        )

    def _make_snapshot(self) -> StateSnapshot:
        r, out = self._readings, self._out
        off = (False, False, False)
        target = tuple(self._hold_um) if out is None else out.targets_um
        on_target = out is not None and out.on_target
        return StateSnapshot(
            t_s=r.t_s,
            tick=self._ticks,
            mode=self._ctl.mode,
            setpoint=self._ctl.setpoint,
            measured=r.sensor_pose,
            true=r.true_pose,
            target_um=(target[0], target[1], target[2]),
            strain_um=r.strain_um,
            voltage_v=r.voltage_v,
            true_l_um=r.true_l_um,
            on_target=on_target,
            on_target_axes=off if out is None else out.on_target_axes,
            saturated=off if out is None else out.saturated,
            moving=out is not None and not on_target,
            halted=self._halted,
            fault=self._fault,
            connected=self._connected,
            move_id=self._applied_move,
            owner=self._gate.owner,
            stats=self._make_stats(),
        )

    # --- the public API other threads call ------------------------------------------

    def snapshot(self) -> StateSnapshot:
        """The latest state (an atomic read of an immutable object)."""
        return self._snapshot

    def check(self, pose: Pose) -> Reachability:
        """Dry run of a pose (PI's VMO?): the actuator targets and any violated limit."""
        return self._ctl.check(pose)

    def request_move(self, pose: Pose, source: str) -> int:
        """Validate and queue an absolute move; returns its move id.

        Raises LimitError (unreachable: names the actuator and limit), FaultError (faulted,
        halted, or the stage is held by a run), ControlError (another operator is in
        control) or NotConnectedError, before anything moves.
        """
        with self._gate.lock:
            move_id = self._gate.admit(pose, self.check(pose), source)
            took = self._gate.take_if_free(source)
            self._queue.put(Move(pose, move_id))
        self._announce_control(took, None, source, forced=False)
        self.bus.publish("move", source, move_id=move_id, **pose._asdict())
        return move_id

    def request_jog(self, axis: Axis, step: float, source: str) -> tuple[Pose, int]:
        """Move the commanded setpoint by ``step`` (µm for x, y; µrad for gamma)."""
        if not math.isfinite(step):
            raise ValueError("step must be finite")
        with self._gate.lock:
            base = self._gate.commanded
            pose = base._replace(**{_AXIS_FIELD[axis]: getattr(base, _AXIS_FIELD[axis]) + step})
            move_id = self._gate.admit(pose, self.check(pose), source)
            took = self._gate.take_if_free(source)
            self._queue.put(Move(pose, move_id))
        self._announce_control(took, None, source, forced=False)
        self.bus.publish("jog", source, move_id=move_id, axis=axis, step=step, **pose._asdict())
        return pose, move_id

    def set_mode(self, mode: LoopMode, source: str) -> None:
        """Switch the end-effector loop (bumpless, in the controller); refused during a run
        (but the run's own) and for anyone but the operator in control."""
        if mode not in ("open", "closed"):
            raise ValueError(f"unknown loop mode {mode!r}")
        with self._gate.lock:
            self._gate.may_act(source)
            took = self._gate.take_if_free(source)
            self._queue.put(SetMode(mode))
        self._announce_control(took, None, source, forced=False)
        self.bus.publish("loop", source, mode=mode)

    def halt(self, source: str) -> None:
        """Stop where the stage is. Always accepted; motion is refused until ``reset``."""
        with self._gate.lock:
            self._gate.halted = True
            self._queue.put(Halt())
        self.bus.publish("halt", source)

    def reset(self, source: str) -> None:
        """Clear a halt or fault; the setpoint becomes where the stage stands. Refused
        during a run and for anyone but the operator in control."""
        here = self.hold_pose(self._snapshot.strain_um)
        with self._gate.lock:
            self._gate.may_act(source)
            took = self._gate.take_if_free(source)
            self._gate.clear(here)
            self._queue.put(Reset(here))
        self._announce_control(took, None, source, forced=False)
        self.bus.publish("reset", source)

    def reserve(self, owner: str) -> None:
        """Hold the stage for ``owner`` (a run): motion from anyone else is refused."""
        with self._gate.lock:
            self._gate.reserve(owner)

    def release(self, owner: str) -> None:
        with self._gate.lock:
            if self._gate.owner == owner:
                self._gate.owner = None

    def wait_until(self, predicate: Callable[[StateSnapshot], bool], timeout_s: float) -> bool:
        """Block until ``predicate(snapshot)`` holds; False after ``timeout_s`` of loop time.

        With the wall clock the loop thread does the stepping; with the virtual clock the
        caller steps the loop itself, so waits take no wall time beyond the computation.
        """
        if self.clock == "virtual":
            for _ in range(math.ceil(timeout_s * self.rate_hz)):
                if predicate(self.step()):
                    return True
            return predicate(self._snapshot)
        with self._tick_cond:
            return self._tick_cond.wait_for(lambda: predicate(self._snapshot), timeout_s)

    def wait_on_target(self, move_id: int, timeout_s: float) -> StateSnapshot:
        """Wait until move ``move_id`` has been applied and is on target; raise on timeout."""

        def arrived(s: StateSnapshot) -> bool:
            return (s.move_id >= move_id and s.on_target) or s.fault is not None or s.halted

        if not self.wait_until(arrived, timeout_s):
            flags = zip(("x", "y", "gamma"), self._snapshot.on_target_axes, strict=True)
            axes = ", ".join(f"{a} {'on target' if ok else 'not yet'}" for a, ok in flags)
            raise SettleTimeoutError(
                f"move {move_id} not on target within {timeout_s:g} s ({axes})"
            )
        snap = self._snapshot
        if snap.fault is not None:
            raise FaultError(f"the stage faulted during move {move_id}: {snap.fault}")
        if snap.halted:
            raise FaultError(f"the stage was halted during move {move_id}")
        return snap

    # --- control (issue 10): who may act; forwarded by the stage process -------------

    @property
    def control_holder(self) -> str | None:
        """The operator in control (an identity of ``server.identity``), None when free."""
        return self._gate.holder

    def claim_control(self, source: str, force: bool = False) -> str | None:
        """Take control for ``source``'s identity; returns the previous holder.

        Free or already ours: taken quietly. Held by another: ControlError unless
        ``force``, and then taken, logged as forced and announced to every client, the
        one who lost it included. A run in progress keeps the stage either way.
        """
        who = holder_of(source)
        if who.startswith(RUN_PREFIX):
            raise ValueError("a run cannot hold control")
        with self._gate.lock:
            previous = self._gate.holder
            if previous is not None and previous != who and not force:
                raise ControlError(f"{previous} is in control; claim with force to take it")
            self._gate.holder = who
        if previous != who:
            self._announce_control(who, previous, source, forced=previous is not None)
        return previous

    def release_control(self, source: str) -> bool:
        """Give control up; False (nothing changes) when ``source`` does not hold it."""
        who = holder_of(source)
        with self._gate.lock:
            if self._gate.holder != who:
                return False
            self._gate.holder = None
        self.bus.publish("control", source, holder=None, previous=who, forced=False)
        return True

    def reserve_for(self, owner: str, source: str) -> None:
        """Hold the stage for run ``owner``, started by ``source``, who must be in control
        (or take it, when free): one check, under the gate's lock."""
        with self._gate.lock:
            self._gate.may_act(source)
            took = self._gate.take_if_free(source)
            self._gate.reserve(owner)
        self._announce_control(took, None, source, forced=False)

    def _announce_control(
        self, holder: str | None, previous: str | None, source: str, forced: bool
    ) -> None:
        if holder is not None:
            self.bus.publish("control", source, holder=holder, previous=previous, forced=forced)


_AXIS_FIELD: dict[str, str] = {"x": "x_um", "y": "y_um", "gamma": "gamma_urad"}
_NO_READINGS = Readings(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), None)
_RT_PRIORITY = 10  # low among real-time priorities: above every ordinary process


def _raise_priority() -> None:
    """Ask Linux to schedule this thread first (SCHED_FIFO), as a servo thread should.

    A tick takes a tenth of its period and the thread sleeps to the next deadline, so
    it cannot hog a core; without the privilege (CAP_SYS_NICE) it stays an ordinary thread.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(_RT_PRIORITY))
    except (AttributeError, OSError) as exc:
        log.info("control loop runs at normal priority (no SCHED_FIFO: %s)", exc)
    else:
        log.info("control loop thread scheduled SCHED_FIFO, priority %d", _RT_PRIORITY)
