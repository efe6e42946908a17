"""The control loop's real-time core: one thread that steps the controller and the Stage on
fixed deadlines, and nothing else.

``step()`` is public, never sleeps, and is what tests call. Requests are admitted in the
caller's thread (``server.stage_process.admission``) and queued; the loop applies them at
the start of its next tick. The state leaves as a frozen ``StateSnapshot`` replaced
atomically. An exception in a tick halts the stage and records a fault that refuses motion
until a reset; it is logged, never swallowed. A lost link is handed to the supervisor
(``server.stage_process.supervision``), which reconnects off the tick path. Parameters,
calibrations and control are administered beside the core and swapped in between two ticks
(``between_ticks``). A scan's path is streamed into the controller a sample per tick
(``server.stage_process.stream_feed``), or played by the device itself while the loop is
passive, commanding nothing. Nothing here does I/O before ``open``.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace

import numpy as np

from server.common.columns import COLUMNS
from server.common.errors import FaultError, NotConnectedError, SettleTimeoutError
from server.common.events import EventBus
from server.common.snapshot import (
    RV_PROBE,
    RV_SERVO,
    RV_STRAIN,
    RV_T_S,
    RV_TRUE,
    RV_TRUE_L,
    RV_VOLTAGE,
    ClockName,
    LatencyRing,
    StateSnapshot,
    tick_snapshot,
)
from server.stage_process.backends import Readings, ServoStage, Stage
from server.stage_process.gate import Command, Gate, Halt, Reset, SetMode, SetServo
from server.stage_process.recorder import Recorder
from server.stage_process.stream_feed import ScanCommand, ScanTicks, StreamFeed
from server.stage_process.supervision import Reconnector
from server.stage_process.tick_vector import (
    N_TV,
    NAN3,
    ROW_FROM,
    TV_CLOSED,
    TV_HALTED,
    TV_HOLD,
    TV_MEASURED,
    TV_MOVE,
    TV_NAN,
    TV_OUT,
    TV_SETPOINT,
)
from sim.controller import Controller, UnreachableError
from sim.kinematics import StageKinematics
from sim.types import Actuators, FloatArray, Pose
from sim.workspace import Reachability, StrokeRange

log = logging.getLogger(__name__)

_STATS_EVERY = 100  # ticks between percentile updates: np.percentile is not free
_HALT_APPLIED_S = 0.1
_NO_READINGS = Readings(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), None)
_RT_PRIORITY = 10  # low among real-time priorities: above every ordinary process


class ControlLoop(ScanTicks):
    """Paces ticks of the controller and the stage; see the module docstring."""

    def __init__(
        self,
        stage: Stage,
        controller: Controller,
        kinematics: StageKinematics,
        bus: EventBus,
        rate_hz: float = 1000.0,
        clock: ClockName = "wall",
        realtime: bool = False,
        start_halted: bool = False,
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError("require rate_hz > 0")
        self.stage = stage
        self.bus = bus
        self.controller = controller
        self.kinematics = kinematics
        self.kinematics_version = 0  # bumped at every calibration swap (the link re-fetches)
        self.links = 0  # counts connects and reconnects: what was learnt of the device may be stale
        self.clock: ClockName = clock
        self.realtime = realtime
        self._asked_hz = rate_hz
        self._start_halted = start_halted
        self.gate = Gate(controller.setpoint)
        self._queue: queue.SimpleQueue[Command | ScanCommand] = queue.SimpleQueue()
        self._step_lock = threading.Lock()
        self._tick_cond = threading.Condition()
        self._ring = LatencyRing()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._stop_now = False  # a halt asked from another thread, not yet applied
        # Loop-thread state (touched only inside step(), under _step_lock): one tick's
        # numbers in one vector (``server.stage_process.tick_vector``).
        self._tv = np.zeros(N_TV)
        self._tv[TV_NAN] = math.nan
        self._targets_in = tuple(self._tv[at : at + 3] for at in TV_OUT)  # views: no copies
        self._active = False  # a controller output was applied
        self._slot = 0  # which output buffer holds the applied output
        self._on_target = False
        self._has_measured = False
        self._seen: tuple[object, ...] = ()  # setpoint, mode, halted, move id last written
        self._packed: Callable[[FloatArray | None, float, FloatArray], None] | None = None
        self._waiters = 0  # threads in wait_until: the tick notifies only when there are
        self._fault: str | None = None
        self._connected = False
        self._halted = False
        self._passive = False  # the device plays a path of its own: command nothing
        self._feed: StreamFeed | None = None  # a path streamed into the controller
        self._applied_move = 0
        self._set_hold(Actuators(0.0, 0.0, 0.0))
        self._read(_NO_READINGS)  # NaN probes, pose and truth until the first readings
        self.supervisor = Reconnector(self, stop=self._stop)
        self._ticks = 0
        self._overruns = 0
        self._periods = 1  # periods of time the next tick covers (more after an overrun)
        self._lateness_s = 0.0
        self._percentiles = self._ring.window()
        self._set_rate(min(rate_hz, stage.info.max_rate_hz))
        self._snapshot = self._make_snapshot(self._row())

    def _set_rate(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self._period_s = 1.0 / rate_hz
        self.recorder = Recorder(rate_hz)

    # --- connecting, the thread ---------------------------------------------------------

    def open(self) -> Readings | None:
        """Open the stage and fit the controller to its rate and stroke; its first readings.

        A device that cannot be reached yet is a fault the supervisor retries (the console
        serves meanwhile, 503 for motion): None then."""
        with self._step_lock:
            if self._start_halted:  # a restarted stage process: hold what the device holds
                self._halted = self.gate.halted = True
            try:
                first = self.stage.connect()
            except NotConnectedError as exc:
                self._on_fault(exc)
                return None
            # The loop runs no faster than the backend can exchange (a TCP link's round trips).
            self._set_rate(min(self._asked_hz, self.stage.info.max_rate_hz))
            fit_controller(self.controller, self.stage.info.stroke, self.rate_hz)
            return first

    def attach(self, first: Readings) -> None:
        """Begin from the first readings, the setpoint where the device holds: called once
        the parameters and the calibration are in force, whose pose map it uses."""
        with self._step_lock:
            self._attach(first)
            self._snapshot = self._make_snapshot(self._row())

    def _attach(self, readings: Readings) -> None:
        """Connected (first time or again): readings, the fast exchange, the held targets."""
        self._packed = getattr(self.stage, "exchange_packed", None)
        self._connected = True
        self.links += 1
        self._read(readings)
        self._take_position()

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
        self.supervisor.join()
        with self._step_lock:
            try:
                self.stage.close()  # the device keeps holding its targets: nothing moves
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

    # --- one tick -------------------------------------------------------------------------

    def step(self) -> StateSnapshot:
        """One tick: apply queued commands, update the controller, exchange with the stage."""
        with self._step_lock:
            t0 = time.perf_counter()
            dt_s = self._periods * self._period_s
            self._periods = 1
            try:
                if not self._queue.empty():
                    self._drain()
                if self._fault is None:
                    self._tick(dt_s)
            except Exception as exc:
                self._on_fault(exc)
            self._ticks += 1
            row = self._row()  # the recorder's row, then the snapshot's own copy of the tick
            self.recorder.add(row, self._applied_move, self._active and self._on_target)
            late = self._lateness_s if self.clock == "wall" else 0.0
            self._ring.add(late, time.perf_counter() - t0)
            if self._ticks % _STATS_EVERY == 0:
                self._percentiles = self._ring.window()
            snap = self._snapshot = self._make_snapshot(row)
        if self._waiters:  # read after the snapshot is out: see wait_until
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
        if not self._connected:
            return  # the supervisor owns the link until it is back
        if self._halted or self._passive:
            self._exchange(None, dt_s)
            return
        nxt = 1 - self._slot  # the applied output stays in its buffer until this one is
        feed = self._feed
        if feed is not None and not feed.put(self.controller.state, self._tv, dt_s):
            feed = self._feed = None
        on_target = self.controller.update_into(
            self._tv, RV_STRAIN, TV_MEASURED, self._has_measured, dt_s, TV_OUT[nxt]
        )
        if feed is not None and feed.took(dt_s):
            self._end_stream("completed")
        if self._stop_now:  # a halt overtook this tick: command nothing
            self._exchange(None, dt_s)
            return
        self._exchange(self._targets_in[nxt], dt_s)
        self._slot, self._active, self._on_target = nxt, True, on_target

    def _exchange(self, targets_um: FloatArray | None, dt_s: float) -> None:
        """The stage's exchange into the tick vector, and the pose its probes give.

        A backend's ``exchange_packed`` writes its readings straight into the vector; one
        without it (a wrapper injecting faults, a hardware link) goes through ``exchange``."""
        packed = self._packed
        if packed is not None:
            packed(targets_um, dt_s, self._tv)
            self.kinematics.probes.pose_into(self._tv, RV_PROBE, TV_MEASURED)
            self._has_measured = True
            return
        targets = None if targets_um is None else Actuators(*targets_um.tolist())
        self._read(self.stage.exchange(targets, dt_s))

    def _read(self, r: Readings) -> None:
        """Keep the readings, and the pose the probes give (the one kinematics object).

        A device-reported error faults the loop (halted, refusing motion until a reset),
        with its code and text in the fault that health and the API report."""
        v = self._tv
        v[RV_T_S] = r.t_s
        v[RV_STRAIN : RV_STRAIN + 3] = r.strain_um
        v[RV_VOLTAGE : RV_VOLTAGE + 3] = r.voltage_v
        v[RV_PROBE : RV_PROBE + 3] = NAN3 if r.probe_um is None else r.probe_um
        v[RV_TRUE : RV_TRUE + 3] = NAN3 if r.true_pose is None else r.true_pose
        v[RV_TRUE_L : RV_TRUE_L + 3] = NAN3 if r.true_l_um is None else r.true_l_um
        on = r.servo_on
        v[RV_SERVO], v[RV_SERVO + 1], v[RV_SERVO + 2] = float(on[0]), float(on[1]), float(on[2])
        if r.device_error is not None:
            raise r.device_error
        if r.probe_um is None:
            v[TV_MEASURED : TV_MEASURED + 3] = NAN3
            self._has_measured = False
        else:
            self.kinematics.pose_into(v, RV_PROBE, TV_MEASURED)
            self._has_measured = True

    def _set_hold(self, held_um: Actuators) -> None:
        """The targets the device holds (what the row and the snapshot show when halted)."""
        self._hold_um = held_um
        self._tv[TV_HOLD : TV_HOLD + 3] = held_um

    def _drain(self) -> None:
        while True:
            try:
                cmd = self._queue.get_nowait()
            except queue.Empty:
                return
            self._apply(cmd)

    def _apply(self, cmd: Command | ScanCommand) -> None:
        if isinstance(cmd, Halt):
            self._end_stream("halted", "the stage was halted", hold=False)
            self._halted = True
            self._active = False
            if self._connected:
                self._exchange(None, 0.0)
                self._set_hold(self.stage.held_targets())
        elif isinstance(cmd, Reset):
            self._reset()
        elif isinstance(cmd, SetMode):
            self.controller.set_mode(cmd.mode)
        elif isinstance(cmd, ScanCommand):
            self._apply_scan(cmd)
        elif isinstance(cmd, SetServo):
            self._apply_servo(cmd)
        elif not (self._halted or self._fault):  # a move queued just before a halt is dropped
            try:
                self.controller.set_setpoint(cmd.pose)
            except UnreachableError as exc:  # admitted just before a calibration refused it
                self.bus.publish("refused", "loop", reason=str(exc), **cmd.pose._asdict())
                return
            self._applied_move = cmd.move_id

    def _take_position(self) -> Pose:
        """Make the device's held targets the setpoint: start-up, reconnect and reset never jump."""
        self._set_hold(self.stage.held_targets())
        here = self.pose_at(self._hold_um)
        ctl = self.controller
        mode = ctl.mode
        ctl.reset()  # clears the integrators, and the mode, which the operator chose
        ctl.set_mode(mode)
        ctl.set_setpoint(here)
        with self.gate.lock:
            self.gate.commanded = here
        return here

    def _apply_servo(self, cmd: SetServo) -> None:
        """The operator's servo switch, in the thread that owns the link, between ticks."""
        stage = self.stage
        try:
            if not (self._halted or self._fault):
                raise FaultError("the servo is switched only while halted: press HALT first")
            if not isinstance(stage, ServoStage):
                raise FaultError("this stage's servo cannot be switched from the console")
            stage.set_servo(dict(cmd.servo_on))
        except Exception as exc:
            cmd.done.set_exception(exc)
        else:
            cmd.done.set_result(None)

    def _reset(self) -> None:
        """Clear fault and halt; the setpoint becomes where the device holds: nothing jumps."""
        if not self._connected:
            raise NotConnectedError("the stage is not connected; waiting for the link to return")
        self.stage.rearm()
        self._stop_now = False
        self._fault = None
        self._halted = False
        self._active = False
        self._take_position()

    def _on_fault(self, exc: BaseException) -> None:
        log.error("control loop fault: %r", exc, exc_info=exc)
        message = f"{type(exc).__name__}: {exc}"
        self._fault = message
        self._active = False
        self._end_stream("faulted", message, hold=False)
        if isinstance(exc, NotConnectedError):
            self._connected = False
            self.supervisor.start()
        else:
            try:
                self.stage.emergency_stop()
            except Exception:
                log.exception("stopping the stage after a fault failed too")
        self.gate.set_fault(message, connected=self._connected)
        self.bus.publish("fault", "loop", message=message)

    def link_returned(self, readings: Readings) -> None:
        """The supervisor reached the device again: connected, but halted until a reset."""
        with self._step_lock:
            self._read(readings)
            self._packed = getattr(self.stage, "exchange_packed", None)
            self._set_hold(self.stage.held_targets())
            self._connected = True
            self.links += 1
            self._halted = True
        with self.gate.lock:
            self.gate.connected = True
            self.gate.halted = True
        self.bus.publish("reconnected", "loop", identity=self.stage.info.identity)

    def _row(self) -> FloatArray:
        """This tick's row (``server.common.snapshot.N_ROW``: the recorder's columns, then
        the saturated flags): one gather of the tick vector, by whether an output is applied."""
        v, ctl = self._tv, self.controller
        seen = (ctl.setpoint, ctl.mode, self._halted, self._applied_move)
        if seen != self._seen:  # changed by a command, a reset or a calibration: rarely
            self._seen = seen
            v[TV_SETPOINT : TV_SETPOINT + 3] = ctl.setpoint
            v[TV_CLOSED] = float(ctl.mode == "closed")
            v[TV_HALTED] = float(self._halted)
            v[TV_MOVE] = float(self._applied_move)
        return v[ROW_FROM[self._slot if self._active else 2]]

    def _make_snapshot(self, row: FloatArray) -> StateSnapshot:
        """The tick's snapshot: its row (a fresh array) and the scalars, decoded when read."""
        return tick_snapshot(
            row,
            (
                self._ticks, self._fault, self._connected, self.gate.owner,
                self.kinematics_version, self._active, self.rate_hz, self.clock,
                self._overruns, self._percentiles,
            ),
        )  # fmt: skip

    # --- what other threads call ----------------------------------------------------------

    def snapshot(self) -> StateSnapshot:
        """The latest state (an atomic read of an immutable object)."""
        return self._snapshot

    def check(self, pose: Pose) -> Reachability:
        """Dry run of a pose (PI's VMO?): the actuator targets and any violated limit."""
        return self.controller.check(pose)

    def pose_at(self, l_um: tuple[float, float, float]) -> Pose:
        """The pose the feed-forward puts at these extensions, clipped into the stroke."""
        s = self.stage.info.stroke
        clipped = [min(max(v, s.min_um), s.max_um) for v in l_um]
        return self.kinematics.pose_of(np.asarray(clipped))

    def enqueue(self, command: Command | ScanCommand) -> None:
        """A command admitted by the gate (its lock held): applied at the next tick."""
        self._queue.put(command)

    def halt(self, source: str) -> None:
        """Stop where the stage is, now, from any thread. Always accepted; motion is refused
        until a reset. The backend's thread-safe stop acts before the queue is read."""
        self._stop_now = True  # one store: atomic, seen by the loop thread's next read
        with self.gate.lock:
            self.gate.halted = True
        try:
            self.stage.emergency_stop()
        finally:
            self._queue.put(Halt())
            self.bus.publish("halt", source)
        if self.running:  # answer once applied: a state read after the halt shows it
            self.wait_until(lambda snap: snap.halted, _HALT_APPLIED_S)

    @contextmanager
    def between_ticks(self) -> Iterator[None]:
        """Hold the loop between two ticks, its queue applied: administration swaps the
        controller's configuration or the kinematics object here, all at once."""
        with self._step_lock:
            try:  # commands admitted under the old configuration are applied under it
                self._drain()
            except Exception as exc:
                self._on_fault(exc)
                raise FaultError(f"the loop faulted before the change: {exc}") from exc
            yield

    def recorder_window(
        self,
        since_s: float | None,
        until_s: float | None,
        columns: list[str] | None,
        max_rows: int | None = None,
    ) -> tuple[list[str], FloatArray]:
        """Recorded ticks with ``t_s`` in [since_s, until_s]; ValueError for a bad column."""
        names, rows, _ = self.recorder.window(since_s, until_s, columns, max_rows)
        return names, rows

    def move_trace(self, move_id: int) -> tuple[list[str], FloatArray] | None:
        """A move from its command to on target plus a margin; None if not (or no longer) held."""
        rows = self.recorder.move(move_id)
        return None if rows is None else (list(COLUMNS), rows)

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
        with self._tick_cond:  # counted first, so a tick after the predicate's read notifies
            self._waiters += 1
            try:
                return self._tick_cond.wait_for(lambda: predicate(self._snapshot), timeout_s)
            finally:
                self._waiters -= 1

    def wait_on_target(self, move_id: int, timeout_s: float) -> StateSnapshot:
        """Wait until move ``move_id`` has been applied and is on target; raise on timeout."""

        # A halt or fault counts only from a tick that drained the queue after the move's
        # command went in (it did before this call): tick M is out, M+1 may have drained
        # before it, M+2 did not. Before that, the snapshot may still show the halt that a
        # queued reset clears (a move right after a reset was reported halted, under load).
        fresh_from = self._snapshot.tick + 2

        def arrived(s: StateSnapshot) -> bool:
            if s.move_id >= move_id and s.on_target:
                return True
            return s.tick >= fresh_from and (s.fault is not None or s.halted)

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


def fit_controller(controller: Controller, stroke: StrokeRange, rate_hz: float) -> None:
    """Give the controller the stroke and rate of the stage as connected (a device reports
    its travel range, TMN?/TMX?, and its link sets the rate) before the first tick."""
    config = controller.config
    if config.stroke == stroke and config.rate_hz == rate_hz:
        return
    try:
        controller.configure(replace(config, stroke=stroke, rate_hz=rate_hz))
    except ValueError:
        # A slower loop (a TCP link's round trips) with the same integral gain takes a
        # bigger step per tick, and its estimator must average at least two ticks; keep
        # the gain per tick instead (ki T), which the stability check admits.
        ki_per_s = config.ki_per_s * rate_hz / config.rate_hz
        tau_s = max(config.estimator_tau_s, 2.0 / rate_hz)
        log.warning("loop at %g Hz: integral gain scaled to %.3g /s, estimator %.3g s to "
                    "stay stable", rate_hz, ki_per_s, tau_s)  # fmt: skip
        controller.configure(replace(config, stroke=stroke, rate_hz=rate_hz, ki_per_s=ki_per_s,
                                     estimator_tau_s=tau_s))  # fmt: skip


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
