"""The control loop: one thread that steps the controller and the Stage on fixed deadlines.

``step()`` is public, never sleeps, and is what tests call. Requests from other threads
(REST handlers, the 3D view, a run) are validated synchronously in the caller's thread
under a small lock, then queued; the loop applies them at the start of its next tick. The
state leaves as a frozen ``StateSnapshot`` replaced atomically. An exception in a tick
halts the stage and records a fault that refuses motion until ``reset``; it is logged,
never swallowed.
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.calibrations import EQ5, CalibrationStore, Version, kinematics_to_wire
from server.events import EventBus
from server.identity import holder_of
from server.loop_api import Axis
from server.loop_state import RUN_PREFIX, Command, ControlError, Gate, Halt, Move, Reset, SetMode
from server.recorder import INDEX, Recorder, select
from server.snapshot import (
    N_ROW,
    N_RV,
    ROW_SATURATED,
    RV_PROBE,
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
from server.stages import (
    FaultError,
    LimitError,
    NotConnectedError,
    Readings,
    SettleTimeoutError,
    Stage,
)
from sim import control_law as law
from sim.controller import Controller, ControllerConfig, LoopMode, Model, UnreachableError
from sim.controller_config import UnstableConfigError
from sim.kinematics import StageKinematics
from sim.models import LinearModel, model_from_dict
from sim.types import Actuators, FloatArray, Pose
from sim.workspace import Reachability, StrokeRange

log = logging.getLogger(__name__)

_STATS_EVERY = 100  # ticks between percentile updates: np.percentile is not free


class ControlLoop:
    """Owns the controller and the stage; see the module docstring for the threading."""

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
        params_path: Path | None = None,
        calibrations_dir: Path | None = None,
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError("require rate_hz > 0")
        self.stage = stage
        self.bus = bus
        try:  # first, since a device's info (stroke, rate) is known once connected
            first: Readings | NotConnectedError = stage.connect()
        except NotConnectedError as exc:  # serve anyway: 503 while the reconnector retries
            first = exc
        # The loop runs no faster than the backend can exchange (a TCP link's round trips).
        self.rate_hz = min(rate_hz, stage.info.max_rate_hz)
        _fit_controller(controller, stage.info.stroke, self.rate_hz)
        self.clock: ClockName = clock
        self._wall = clock == "wall"
        self.realtime = realtime
        self._ctl = controller
        self.kinematics = kinematics
        self._period_s = 1.0 / self.rate_hz
        self._queue: queue.SimpleQueue[Command] = queue.SimpleQueue()
        self._step_lock = threading.Lock()
        self._tick_cond = threading.Condition()
        self._gate = Gate(controller.setpoint)
        self._ring = LatencyRing()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._stop_now = False  # a halt asked from another thread, not yet applied
        self._params_path = params_path
        self._load_parameters()
        self.kinematics_version = 0  # bumped at every calibration swap (StageLink re-fetches)
        self._calibrations = (
            None if calibrations_dir is None else CalibrationStore(calibrations_dir)
        )
        self._load_calibration()
        self.recorder = Recorder(self.rate_hz)
        # Loop-thread state (touched only inside step(), under _step_lock). One tick's
        # numbers live in one float64 vector (layout ``_TV_*``): the stage's readings, the
        # controller's output in two buffers (the one applied and the next), the probes'
        # pose, the setpoint and the held targets; the recorder's row is one gather of it.
        self._tv = np.zeros(_N_TV)
        self._tv[_TV_NAN] = math.nan
        self._targets_in = tuple(self._tv[at : at + 3] for at in _TV_OUT)  # views: no copies
        self._active = False  # a controller output was applied (the old ``out is not None``)
        self._slot = 0  # which output buffer holds the applied output
        self._on_target = False
        self._has_measured = False
        self._seen: tuple[object, ...] = ()  # setpoint, mode, halted, move id last written
        self._packed = _packed_exchange(stage)
        self._stage_vars: dict[str, Any] = getattr(stage, "__dict__", {})
        self._waiters = 0  # threads in wait_until: the tick notifies only when there are
        self._fault: str | None = None
        self._connected = True
        self._halted = False
        self._set_hold(Actuators(0.0, 0.0, 0.0))
        self._reconnector: threading.Thread | None = None
        self.reconnect_backoff_s = (0.2, 5.0)  # first and longest wait between attempts
        self._applied_move = 0
        self._read(_NO_READINGS)  # NaN probes, pose and truth until the first readings
        if isinstance(first, NotConnectedError):
            self._on_fault(first)
        else:
            self._read(first)
            self._take_position()
        if start_halted:  # a restarted stage process: hold what the device holds
            self._halted = self._gate.halted = True
        self._ticks = 0
        self._overruns = 0
        self._periods = 1  # periods of time the next tick covers (more after an overrun)
        self._lateness_s = 0.0
        self._percentiles = self._ring.window()
        self._snapshot = self._make_snapshot(self._row())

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

    # --- one tick -----------------------------------------------------------------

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
            late = self._lateness_s if self._wall else 0.0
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
            return  # the reconnector owns the link until it is back
        if self._halted:
            self._exchange(None, dt_s)
            return
        nxt = 1 - self._slot  # the applied output stays in its buffer until this one is
        on_target = self._ctl.update_into(
            self._tv, RV_STRAIN, _TV_MEASURED, self._has_measured, dt_s, _TV_OUT[nxt]
        )
        if self._stop_now:  # a halt overtook this tick: command nothing
            self._exchange(None, dt_s)
            return
        packed, v = self._packed, self._tv
        if packed is not None and "exchange" not in self._stage_vars:  # _exchange, inlined
            packed(self._targets_in[nxt], dt_s, v)
            self.kinematics.probes.pose_into(v, RV_PROBE, _TV_MEASURED)  # a call less
            self._has_measured = True
        else:
            self._exchange(self._targets_in[nxt], dt_s)
        self._slot, self._active, self._on_target = nxt, True, on_target

    def _exchange(self, targets_um: FloatArray | None, dt_s: float) -> None:
        """The stage's exchange into the tick vector, and the pose its probes give.

        A backend's ``exchange_packed`` writes its readings straight into the vector; it
        is used while ``exchange`` is the backend's own (a subclass or a test that
        replaces ``exchange`` is driven through it)."""
        packed = self._packed
        if packed is not None and "exchange" not in self._stage_vars:
            packed(targets_um, dt_s, self._tv)
            self.kinematics.pose_into(self._tv, RV_PROBE, _TV_MEASURED)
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
        v[RV_PROBE : RV_PROBE + 3] = _NAN3 if r.probe_um is None else r.probe_um
        v[RV_TRUE : RV_TRUE + 3] = _NAN3 if r.true_pose is None else r.true_pose
        v[RV_TRUE_L : RV_TRUE_L + 3] = _NAN3 if r.true_l_um is None else r.true_l_um
        if r.device_error is not None:
            raise r.device_error
        if r.probe_um is None:
            v[_TV_MEASURED : _TV_MEASURED + 3] = _NAN3
            self._has_measured = False
        else:
            self.kinematics.pose_into(v, RV_PROBE, _TV_MEASURED)
            self._has_measured = True

    def _set_hold(self, held_um: Actuators) -> None:
        """The targets the device holds (what the row and the snapshot show when halted)."""
        self._hold_um = held_um
        self._tv[_TV_HOLD : _TV_HOLD + 3] = held_um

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
            self._active = False
            if self._connected:
                self._exchange(None, 0.0)
                self._set_hold(self.stage.held_targets())
        elif isinstance(cmd, Reset):
            self._reset()
        elif isinstance(cmd, SetMode):
            self._ctl.set_mode(cmd.mode)
        elif not (self._halted or self._fault):  # a move queued just before a halt is dropped
            try:
                self._ctl.set_setpoint(cmd.pose)
            except UnreachableError as exc:  # admitted just before a calibration refused it
                self.bus.publish("refused", "loop", reason=str(exc), **cmd.pose._asdict())
                return
            self._applied_move = cmd.move_id

    def _take_position(self) -> Pose:
        """Make the device's held targets the setpoint: start-up, reconnect and reset never jump."""
        self._set_hold(self.stage.held_targets())
        here = self.pose_at(self._hold_um)
        mode = self._ctl.mode
        self._ctl.reset()  # clears the integrators, and the mode, which the operator chose
        self._ctl.set_mode(mode)
        self._ctl.set_setpoint(here)
        with self._gate.lock:
            self._gate.commanded = here
        return here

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
        if isinstance(exc, NotConnectedError):
            self._connected = False
            self._start_reconnector()
        else:
            try:
                self.stage.emergency_stop()
            except Exception:
                log.exception("stopping the stage after a fault failed too")
        self._gate.set_fault(message, connected=self._connected)
        self.bus.publish("fault", "loop", message=message)

    def _start_reconnector(self) -> None:
        if self._reconnector is not None and self._reconnector.is_alive():
            return
        self._reconnector = threading.Thread(
            target=self._reconnect, name="stage-reconnect", daemon=True
        )
        self._reconnector.start()

    def _reconnect(self) -> None:
        """Supervise the link off the tick path: retry with backoff until connected or stopped."""
        wait_s, longest_s = self.reconnect_backoff_s
        while not self._stop.wait(wait_s):
            try:
                readings = self.stage.connect()
            except Exception as exc:
                log.info("stage still unreachable (%s); retrying in %.1f s", exc, wait_s)
                wait_s = min(2 * wait_s, longest_s)
                continue
            with self._step_lock:
                self._read(readings)
                self._set_hold(self.stage.held_targets())
                self._connected = True
                self._halted = True  # back, but halted: a reset re-arms the console
            with self._gate.lock:
                self._gate.connected = True
                self._gate.halted = True
            self.bus.publish("reconnected", "loop", identity=self.stage.info.identity)
            return

    def _row(self) -> FloatArray:
        """This tick's row (``server.snapshot.N_ROW``: the recorder's columns, then the
        saturated flags): one gather of the tick vector, by whether an output is applied."""
        v, ctl = self._tv, self._ctl
        seen = (ctl.setpoint, ctl.mode, self._halted, self._applied_move)
        if seen != self._seen:  # changed by a command, a reset or a calibration: rarely
            self._seen = seen
            v[_TV_SETPOINT : _TV_SETPOINT + 3] = ctl.setpoint
            v[_TV_CLOSED] = float(ctl.mode == "closed")
            v[_TV_HALTED] = float(self._halted)
            v[_TV_MOVE] = float(self._applied_move)
        return v[_ROW_FROM[self._slot if self._active else 2]]

    def recorder_window(
        self, since_s: float | None, until_s: float | None, columns: list[str] | None
    ) -> tuple[list[str], FloatArray]:
        """Recorded ticks with ``t_s`` in [since_s, until_s]; ValueError for a bad column."""
        return select(self.recorder.window(since_s, until_s), columns)

    def move_trace(self, move_id: int) -> tuple[list[str], FloatArray] | None:
        """A move from its command to on target plus a margin; None if not (or no longer) held."""
        rows = self.recorder.move(move_id)
        return None if rows is None else select(rows, None)

    # --- helpers ------------------------------------------------------------------

    def _clip(self, l_um: tuple[float, float, float]) -> Actuators:
        s = self.stage.info.stroke
        lo, hi = s.min_um, s.max_um
        return Actuators(*(min(max(v, lo), hi) for v in l_um))

    def pose_at(self, l_um: tuple[float, float, float]) -> Pose:
        """The pose the feed-forward puts at these extensions, clipped into the stroke."""
        return self.kinematics.pose_of(np.asarray(self._clip(l_um)))

    def _make_snapshot(self, row: FloatArray) -> StateSnapshot:
        """The tick's snapshot: its row (a fresh array) and the scalars, decoded when read."""
        return tick_snapshot(
            row,
            (
                self._ticks,
                self._fault,
                self._connected,
                self._gate.owner,
                self.kinematics_version,
                self._active,
                self.rate_hz,
                self.clock,
                self._overruns,
                self._percentiles,
            ),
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
        if self.running:  # answer once applied: a state read after the switch shows it
            self.wait_until(lambda snap: snap.mode == mode or snap.fault is not None, 0.1)

    def halt(self, source: str) -> None:
        """Stop where the stage is, now, from any thread. Always accepted; motion is refused
        until ``reset``. The backend's thread-safe stop acts before the queue is read."""
        self._stop_now = True  # one store: atomic, seen by the loop thread's next read
        with self._gate.lock:
            self._gate.halted = True
        try:
            self.stage.emergency_stop()
        finally:
            self._queue.put(Halt())
            self.bus.publish("halt", source)
        if self.running:  # answer once applied: a state read after the halt shows it
            self.wait_until(lambda snap: snap.halted, _HALT_APPLIED_S)

    def reset(self, source: str) -> None:
        """Clear a halt or fault; the setpoint becomes what the device holds. Refused
        during a run and for anyone but the operator in control."""
        snap = self._snapshot
        if not snap.connected:
            raise NotConnectedError("the stage is not connected; waiting for the link to return")
        here = self.pose_at(snap.target_um)  # what the device was last told to hold
        with self._gate.lock:  # admit moves at once; the tick re-reads the device's targets
            self._gate.may_act(source)
            took = self._gate.take_if_free(source)
            self._gate.clear(here)
            self._queue.put(Reset())
        self._announce_control(took, None, source, forced=False)
        self.bus.publish("reset", source)

    def note_refusal(self, source: str, reason: str, pose: Pose) -> None:
        """Log a refusal decided outside the gate (a 3D click's dry run), for every page."""
        self.bus.publish("refused", source, reason=reason, **pose._asdict())

    # --- controller parameters (GET/PUT /api/controller) -------------------------------

    def controller_parameters(self) -> dict[str, Any]:
        """Every parameter of the controller, unit-suffixed (``ControllerConfig.to_dict``)."""
        return self._ctl.config.to_dict()

    def configure_controller(self, changes: dict[str, Any], source: str) -> dict[str, Any]:
        """Change gains, shaping, filter, tolerance or window between two ticks.

        Raises ValueError for an unknown, read-only, non-finite or unstable set (the
        discrete closed-loop poles are checked by ``ControllerConfig``); nothing changes then.
        """
        fixed = sorted(READ_ONLY_PARAMETERS & set(changes))
        if fixed:
            raise ValueError(f"{', '.join(fixed)}: set by the stage or a calibration, not here")
        for key, value in changes.items():
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{key} must be a number")
            if not math.isfinite(value):
                raise ValueError(f"{key} must be finite")
        config = ControllerConfig.from_dict(changes, base=self._ctl.config)
        with self._step_lock:
            self._ctl.configure(config)
        self._save_parameters()
        self.bus.publish("controller", source, changes=changes)
        return config.to_dict()

    def _load_parameters(self) -> None:
        if self._params_path is None or not self._params_path.is_file():
            return
        try:
            saved = json.loads(self._params_path.read_text())
            changes = {k: v for k, v in saved.items() if k not in READ_ONLY_PARAMETERS}
            self._ctl.configure(ControllerConfig.from_dict(changes, base=self._ctl.config))
        except (OSError, ValueError, TypeError) as exc:
            log.error("ignoring saved controller parameters %s: %s", self._params_path, exc)

    def _save_parameters(self) -> None:
        if self._params_path is None:
            return
        kept = {
            k: v for k, v in self._ctl.config.to_dict().items() if k not in READ_ONLY_PARAMETERS
        }
        tmp = self._params_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(kept, indent=1))
        os.replace(tmp, self._params_path)

    # --- calibration (issue 13): the kinematics object swapped between two ticks ---------

    def apply_calibration(
        self, model_dict: Any, source: str, validation: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        """Apply a model (``sim.models`` JSON) to control, reachability and the pose maps.

        ValueError for a bad model, LimitError when the present setpoint is out of stroke
        with it; nothing changes then. Stored as a new version, which becomes active.
        """
        model = model_from_dict(model_dict)
        store = self._calibration_store()
        self._swap_model(model, source)
        version = store.save(model.to_dict(), source, validation)
        store.set_active(version)
        return self._announce_calibration(version, model, source)

    def revert_calibration(self, version: Version, source: str) -> dict[str, Any]:
        """Make an earlier version (or ``"eq5"``) active again; KeyError: no such version."""
        store = self._calibration_store()
        model = self._stored_model(store, version)
        self._swap_model(model, source)
        store.set_active(version)
        return self._announce_calibration(version, model, source)

    def kinematics_model(self) -> dict[str, Any]:
        """The kinematics object in force (``server.calibrations.kinematics_to_wire``)."""
        return {**kinematics_to_wire(self.kinematics), "version": self.kinematics_version}

    def _calibration_store(self) -> CalibrationStore:
        if self._calibrations is None:
            raise ValueError("this console keeps no calibrations (no data directory)")
        return self._calibrations

    def _stored_model(self, store: CalibrationStore, version: Version) -> Model:
        if version == EQ5:
            return LinearModel(StageKinematics.default().jacobian)
        return model_from_dict(store.load(int(version))["model"])

    def _swap_model(self, model: Model, source: str) -> None:
        """Controller and kinematics replaced at once, between two ticks, or not at all."""
        kin = StageKinematics.from_model(model, self.kinematics.probes)
        config = replace(self._ctl.config, jacobian=kin.jacobian)
        with self._step_lock:
            try:  # commands admitted under the old model are applied under it
                self._drain()
            except Exception as exc:
                self._on_fault(exc)
                raise FaultError(f"the loop faulted before the calibration: {exc}") from exc
            with self._gate.lock:
                self._gate.may_act(source)  # never under a run: it would change mid-protocol
                for pose in (self._ctl.setpoint, self._gate.commanded):
                    reach = kin.check(config.stroke, pose)
                    if not reach.reachable:
                        worst = reach.limiting
                        detail = worst.describe() if worst is not None else "unreachable"
                        raise LimitError(
                            f"the setpoint is unreachable with this calibration: {detail}",
                            reach.violations,
                        )
                self._ctl.configure(config, model)
                self.kinematics = kin
                self.kinematics_version += 1  # published by the next tick, with its targets

    def _announce_calibration(self, version: Version, model: Model, source: str) -> dict[str, Any]:
        self.bus.publish("calibration", source, version=version, model_kind=model.kind,
                         kinematics_version=self.kinematics_version)  # fmt: skip
        return {"active": version, "kinematics_version": self.kinematics_version,
                "model": model.to_dict()}  # fmt: skip

    def _load_calibration(self) -> None:
        """The active version at start-up (a restarted stage process keeps its calibration)."""
        store = self._calibrations
        if store is None or store.active() == EQ5:
            return
        try:
            model = self._stored_model(store, store.active())
            config = replace(self._ctl.config, jacobian=self._linear_part(model))
            self._ctl.configure(config, model)
        except (KeyError, ValueError, OSError) as exc:
            log.error("active calibration not applied, eq. 5 in force: %s", exc)
            return
        self.kinematics = StageKinematics.from_model(model, self.kinematics.probes)

    @staticmethod
    def _linear_part(model: Model) -> FloatArray:
        return model.jacobian if isinstance(model, LinearModel) else model.linear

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


_HALT_APPLIED_S = 0.1
READ_ONLY_PARAMETERS = frozenset({"jacobian", "stroke_min_um", "stroke_max_um", "rate_hz"})
_AXIS_FIELD: dict[str, str] = {"x": "x_um", "y": "y_um", "gamma": "gamma_urad"}
_NAN3 = (math.nan, math.nan, math.nan)
_NO_READINGS = Readings(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), None)
# The tick vector: the readings (``server.snapshot.RV_*``), two controller outputs (each
# ``sim.control_law.O_*`` and its all-on-target flag), the probes' pose, the setpoint, the
# held targets, the closed/halted/move-id of the row, and a NaN and a zero to gather.
_OUT_N = law.N_OUT + 1
_TV_OUT = (N_RV, N_RV + _OUT_N)
_TV_MEASURED = N_RV + 2 * _OUT_N
_TV_SETPOINT, _TV_HOLD = _TV_MEASURED + 3, _TV_MEASURED + 6
_TV_CLOSED, _TV_HALTED, _TV_MOVE = _TV_HOLD + 3, _TV_HOLD + 4, _TV_HOLD + 5
_TV_NAN, _TV_ZERO = _TV_HOLD + 6, _TV_HOLD + 7
_N_TV = _TV_ZERO + 1


def _row_from(out_at: int | None) -> NDArray[np.intp]:
    """Where each entry of a row comes from in the tick vector, with the output at out_at
    applied (None: none applied, so the reference is the setpoint, the targets the held
    ones, the estimate, correction and per-axis flags NaN, as the recorder has always had)."""
    idx = np.full(N_ROW, _TV_NAN, dtype=np.intp)

    def put(column: str, at: int, n: int = 3) -> None:
        idx[INDEX[column] : INDEX[column] + n] = np.arange(at, at + n)

    idx[INDEX["t_s"]] = RV_T_S
    put("setpoint_x_um", _TV_SETPOINT)
    put("measured_x_um", _TV_MEASURED)
    put("true_x_um", RV_TRUE)
    put("strain_l1_um", RV_STRAIN)
    put("true_l1_um", RV_TRUE_L)
    put("voltage_l1_v", RV_VOLTAGE)
    put("probe1_um", RV_PROBE)
    put("closed_loop_bool", _TV_CLOSED, 1)
    put("halted_bool", _TV_HALTED, 1)
    put("move_id_int", _TV_MOVE, 1)
    if out_at is None:
        put("reference_x_um", _TV_SETPOINT)
        put("target_l1_um", _TV_HOLD)
        idx[INDEX["on_target_bool"]] = _TV_ZERO
        idx[ROW_SATURATED : ROW_SATURATED + 3] = _TV_ZERO
        return idx
    put("reference_x_um", out_at + law.O_REF)
    put("estimate_x_um", out_at + law.O_POSE)
    put("correction_x_um", out_at + law.O_CORR)
    put("target_l1_um", out_at + law.O_TARGETS)
    put("on_target_bool", out_at + law.N_OUT, 1)
    put("on_target_x_bool", out_at + law.O_ONT)
    idx[ROW_SATURATED : ROW_SATURATED + 3] = np.arange(out_at + law.O_SAT, out_at + law.O_SAT + 3)
    return idx


_ROW_FROM = (_row_from(_TV_OUT[0]), _row_from(_TV_OUT[1]), _row_from(None))


def _packed_exchange(stage: Stage) -> Callable[[FloatArray | None, float, FloatArray], None] | None:
    """The backend's ``exchange_packed`` (its exchange into a readings vector), when the
    class that defines it defines ``exchange`` too: a subclass that overrides ``exchange``
    alone (a fault injected for a test) is driven through its ``exchange``."""
    mro = type(stage).__mro__
    owner = next((k for k in mro if "exchange_packed" in vars(k)), None)
    if owner is None or owner is not next((k for k in mro if "exchange" in vars(k)), None):
        return None
    method: Callable[[FloatArray | None, float, FloatArray], None] = stage.exchange_packed  # type: ignore[attr-defined]
    return method


_RT_PRIORITY = 10  # low among real-time priorities: above every ordinary process


def _fit_controller(controller: Controller, stroke: StrokeRange, rate_hz: float) -> None:
    """Give the controller the stroke and rate of the stage as connected (a device reports
    its travel range, TMN?/TMX?, and its link sets the rate) before the first tick."""
    config = controller.config
    if config.stroke == stroke and config.rate_hz == rate_hz:
        return
    try:
        controller.configure(replace(config, stroke=stroke, rate_hz=rate_hz))
    except UnstableConfigError:
        # A slower loop (a TCP link's round trips) with the same integral gain takes a
        # bigger step per tick; keep the gain per tick instead (ki T), which the check admits.
        ki_per_s = config.ki_per_s * rate_hz / config.rate_hz
        log.warning("loop at %g Hz: integral gain scaled to %.3g /s to stay stable", rate_hz,
                    ki_per_s)  # fmt: skip
        controller.configure(replace(config, stroke=stroke, rate_hz=rate_hz, ki_per_s=ki_per_s))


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
