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

from server.calibrations import EQ5, CalibrationStore, Version, kinematics_to_wire
from server.events import EventBus
from server.identity import holder_of
from server.loop_api import Axis
from server.loop_state import RUN_PREFIX, Command, ControlError, Gate, Halt, Move, Reset, SetMode
from server.recorder import Recorder, select
from server.snapshot import ClockName, LatencyRing, LoopStats, StateSnapshot
from server.stages import (
    FaultError,
    LimitError,
    NotConnectedError,
    Readings,
    SettleTimeoutError,
    Stage,
)
from sim.controller import (
    Controller,
    ControllerConfig,
    ControllerOutput,
    LoopMode,
    Model,
    UnreachableError,
)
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
        self._stop_now = threading.Event()  # a halt asked from another thread, not yet applied
        self._params_path = params_path
        self._load_parameters()
        self.kinematics_version = 0  # bumped at every calibration swap (StageLink re-fetches)
        self._calibrations = (
            None if calibrations_dir is None else CalibrationStore(calibrations_dir)
        )
        self._load_calibration()
        self.recorder = Recorder(self.rate_hz)
        # Loop-thread state (touched only inside step(), under _step_lock).
        self._out: ControllerOutput | None = None
        self._fault: str | None = None
        self._connected = True
        self._halted = False
        self._measured: Pose | None = None
        self._hold_um = Actuators(0.0, 0.0, 0.0)
        self._reconnector: threading.Thread | None = None
        self.reconnect_backoff_s = (0.2, 5.0)  # first and longest wait between attempts
        self._readings: Readings = _NO_READINGS
        if isinstance(first, NotConnectedError):
            self._on_fault(first)
        else:
            self._read(first)
            self._take_position()
        if start_halted:  # a restarted stage process: hold what the device holds
            self._halted = self._gate.halted = True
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
                self._drain()
                if self._fault is None:
                    self._tick(dt_s)
            except Exception as exc:
                self._on_fault(exc)
            self._ticks += 1
            self._record()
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
        if not self._connected:
            return  # the reconnector owns the link until it is back
        r = self._readings
        if self._halted:
            self._read(self.stage.exchange(None, dt_s))
            return
        out = self._ctl.update(r.strain_um, self._measured, dt_s)
        if self._stop_now.is_set():  # a halt overtook this tick: command nothing
            self._read(self.stage.exchange(None, dt_s))
            return
        self._read(self.stage.exchange(Actuators(*out.targets_um), dt_s))
        self._out = out

    def _read(self, r: Readings) -> None:
        """Keep the readings, and the pose the probes give (the one kinematics object).

        A device-reported error faults the loop (halted, refusing motion until a reset),
        with its code and text in the fault that health and the API report."""
        self._readings = r
        if r.device_error is not None:
            raise r.device_error
        self._measured = (
            None if r.probe_um is None else self.kinematics.pose_from_probes(r.probe_um)
        )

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
            if self._connected:
                self._read(self.stage.exchange(None, 0.0))
                self._hold_um = self.stage.held_targets()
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
        self._hold_um = self.stage.held_targets()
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
        self._stop_now.clear()
        self._fault = None
        self._halted = False
        self._out = None
        self._take_position()

    def _on_fault(self, exc: BaseException) -> None:
        log.error("control loop fault: %r", exc, exc_info=exc)
        message = f"{type(exc).__name__}: {exc}"
        self._fault = message
        self._out = None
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
                self._hold_um = self.stage.held_targets()
                self._connected = True
                self._halted = True  # back, but halted: a reset re-arms the console
            with self._gate.lock:
                self._gate.connected = True
                self._gate.halted = True
            self.bus.publish("reconnected", "loop", identity=self.stage.info.identity)
            return

    def _record(self) -> None:
        """This tick's row of the recorder (``server.recorder.COLUMNS`` order)."""
        r, out, nan3 = self._readings, self._out, _NAN3
        setpoint = self._ctl.setpoint
        row = [
            r.t_s,
            *setpoint,
            *(setpoint if out is None else out.reference),
            *(self._measured or nan3),
            *(nan3 if out is None else out.pose_estimate),
            *(r.true_pose or nan3),
            *(nan3 if out is None else out.correction),
            *(self._hold_um if out is None else out.targets_um),
            *r.strain_um,
            *(r.true_l_um or nan3),
            *r.voltage_v,
            *(r.probe_um or nan3),
            float(self._ctl.mode == "closed"),
            float(out is not None and out.on_target),
            *(nan3 if out is None else map(float, out.on_target_axes)),
            float(self._halted),
            float(self._applied_move),
        ]
        self.recorder.add(row, self._applied_move, out is not None and out.on_target)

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
            measured=self._measured,
            probe_um=r.probe_um,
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
            kinematics_version=self.kinematics_version,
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
        self._stop_now.set()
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


_HALT_APPLIED_S = 0.1
READ_ONLY_PARAMETERS = frozenset({"jacobian", "stroke_min_um", "stroke_max_um", "rate_hz"})
_AXIS_FIELD: dict[str, str] = {"x": "x_um", "y": "y_um", "gamma": "gamma_urad"}
_NAN3 = (math.nan, math.nan, math.nan)
_NO_READINGS = Readings(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), None)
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
