"""Runs of the paper's Tables II/III protocol on the live stage, in real time.

A run holds the stage (other clients' moves are refused, a halt is not), visits ``n``
random reachable points per loop mode, and persists each point as soon as it settles,
so the operator watches it fill and a crash loses nothing completed. It runs in its own
thread, which only calls the loop's public API, exactly as a lab script would.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from statistics import fmean
from typing import Any, Literal

from server.events import EventBus
from server.loop import ControlLoop
from server.run_trace import TraceCollector, trace_path
from server.snapshot import StateSnapshot
from server.stages import FaultError, StageError
from server.store import StorageError, Store
from sim.controller import LoopMode
from sim.experiments.random_points import draw_points
from sim.types import POSE_FIELDS, Pose

log = logging.getLogger(__name__)

RunLoop = Literal["open", "closed", "both"]


@dataclass(frozen=True)
class RunParams:
    """What ``POST /api/runs`` asks for."""

    n: int
    seed: int
    loop: RunLoop
    settle_timeout_s: float = 5.0
    kind: str = "random_points"

    @property
    def modes(self) -> tuple[LoopMode, ...]:
        return ("open", "closed") if self.loop == "both" else (self.loop,)


def _pose(p: Pose | None) -> dict[str, float] | None:
    return None if p is None else dict(zip(POSE_FIELDS, map(float, p), strict=True))


def _abs_error(a: Pose | None, b: Pose) -> dict[str, float] | None:
    return None if a is None else {f: abs(x - y) for f, x, y in zip(POSE_FIELDS, a, b, strict=True)}


def point_record(desired: Pose, snap: StateSnapshot, settled: bool) -> dict[str, Any]:
    """One row of Table II: desired, what the eddy-current sensors read, the truth, errors."""
    return {
        "desired": _pose(desired),
        "measured": _pose(snap.measured),
        "true": _pose(snap.true),
        "abs_error": _abs_error(snap.measured, desired),
        "true_abs_error": _abs_error(snap.true, desired),
        "settled": settled,
        "t_s": snap.t_s,
    }


def mean_abs_errors(points: Sequence[dict[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
    """Table III from stored points: per loop mode, the mean absolute errors, measured (the
    eddy-current probes, every stage) and true (only a simulator knows it)."""
    out: dict[str, dict[str, dict[str, float]]] = {"measured": {}, "true": {}}
    for mode in ("open", "closed"):
        for kind, key in (("measured", "abs_error"), ("true", "true_abs_error")):
            errors = [p[key] for p in points if p["loop"] == mode and p.get(key) is not None]
            if errors:
                out[kind][mode] = {f: fmean(e[f] for e in errors) for f in POSE_FIELDS}
    return out


class RunManager:
    """Starts, tracks and cancels runs; at most one at a time."""

    def __init__(self, loop: ControlLoop, store: Store, bus: EventBus) -> None:
        self._loop = loop
        self._store = store
        self._bus = bus
        self._lock = threading.Lock()
        self._active: tuple[int, threading.Thread, threading.Event] | None = None

    @property
    def active_id(self) -> int | None:
        active = self._active
        return active[0] if active is not None and active[1].is_alive() else None

    def start(self, params: RunParams, source: str) -> int:
        """Draw the points, hold the stage and start the run's thread; returns the run id."""
        loop = self._loop
        points = draw_points(params.n, params.seed, loop.kinematics, loop.stage.info.stroke)
        with self._lock:
            if self.active_id is not None:
                raise FaultError(f"run {self.active_id} is in progress; cancel it first")
            failing = self._store.write_error
            if failing is not None:  # its points would be lost: run nothing unrecorded
                raise StorageError(f"storage is failing, no run can be recorded: {failing}")
            run_id = self._store.create_run(params.kind, params.__dict__, source)
            owner = f"run:{run_id}"
            try:
                loop.reserve_for(owner, source)
            except StageError as exc:
                self._store.finish_run(run_id, "failed", str(exc))
                raise
            cancel = threading.Event()
            thread = threading.Thread(
                target=self._execute,
                args=(run_id, owner, params, points, cancel),
                name=f"run-{run_id}",
                daemon=True,
            )
            self._active = (run_id, thread, cancel)
            thread.start()
        self._bus.publish("run_started", source, run_id=run_id, params=params.__dict__)
        return run_id

    def cancel(self, run_id: int, source: str) -> bool:
        """Ask the run to stop after the current point; False when it is not running."""
        active = self._active
        if active is None or active[0] != run_id or not active[1].is_alive():
            return False
        active[2].set()
        self._bus.publish("run_cancel", source, run_id=run_id)
        return True

    def stop(self, timeout_s: float = 5.0) -> None:
        """Cancel the active run and join its thread (at shutdown)."""
        active = self._active
        if active is not None:
            active[2].set()
            active[1].join(timeout=timeout_s)

    def _execute(
        self, run_id: int, owner: str, p: RunParams, points: list[Pose], cancel: threading.Event
    ) -> None:
        loop = self._loop
        mode_before = loop.snapshot().mode
        status, message = "completed", None
        trace = TraceCollector(loop)
        try:
            for mode in p.modes:
                loop.set_mode(mode, owner)
                for idx, desired in enumerate(points):
                    if cancel.is_set():
                        raise _CancelledError("cancelled by request")
                    self._visit(run_id, owner, mode, idx, desired, p, cancel.is_set)
                    trace.pull()
        except _CancelledError as exc:
            status, message = "cancelled", str(exc)
        except StageError as exc:
            status, message = "cancelled", f"stopped by the stage: {exc}"
        except Exception as exc:
            log.exception("run %d failed", run_id)
            status, message = "failed", f"{type(exc).__name__}: {exc}"
        finally:
            with contextlib.suppress(StageError):  # while still the owner: nobody else may
                loop.set_mode(mode_before, owner)
            loop.release(owner)
            self._save_trace(trace, run_id, p, status)
            try:
                self._store.finish_run(run_id, status, message)
            except StorageError:  # already remembered for health; the event still goes out
                log.exception("run %d: could not record its end (%s)", run_id, status)
            self._bus.publish("run_finished", owner, run_id=run_id, status=status, message=message)

    def _save_trace(self, trace: TraceCollector, run_id: int, p: RunParams, status: str) -> None:
        attrs = {"run_id": run_id, "kind": p.kind, "params": asdict(p), "status": status,
                 "stage": self._loop.stage.info.kind}  # fmt: skip
        try:
            trace.save(trace_path(self._store.path.parent, run_id), attrs)
        except Exception:  # the points are stored already; a lost trace must not lose them
            log.exception("could not write the trace of run %d", run_id)

    def _visit(
        self,
        run_id: int,
        owner: str,
        mode: LoopMode,
        idx: int,
        desired: Pose,
        p: RunParams,
        cancelled: Callable[[], bool],
    ) -> None:
        loop = self._loop
        move_id = loop.request_move(desired, owner)

        def done(s: StateSnapshot) -> bool:
            arrived = s.move_id >= move_id and s.on_target
            return arrived or cancelled() or s.halted or s.fault is not None

        settled = loop.wait_until(done, p.settle_timeout_s)
        snap = loop.snapshot()
        if snap.halted or snap.fault is not None:
            raise FaultError(snap.fault or "halted")
        if cancelled():
            raise _CancelledError("cancelled by request")
        if snap.mode != mode:  # the gate should make this impossible: never mislabel a point
            raise RunIntegrityError(
                f"point {idx} of the {mode}-loop series was taken in {snap.mode} loop"
            )
        record = point_record(desired, snap, settled and snap.on_target)
        self._store.add_point(run_id, snap.mode, idx, record)  # the mode it was taken in
        self._bus.publish(
            "run_progress", owner, run_id=run_id, loop=mode, idx=idx, n=p.n, point=record
        )


class _CancelledError(Exception):
    pass


class RunIntegrityError(Exception):
    """A point would not be what its run says it is (e.g. taken in the other loop mode)."""
