"""Runs of the paper's protocols on the live stage, in real time (``server.run_kinds``).

A run holds the stage (other clients' moves are refused, a halt is not), runs its kind's
protocol from ``sim.engine`` and persists each point as soon as it settles,
so the operator watches it fill and a crash loses nothing completed. It runs in its own
thread, which only calls the loop's public API, exactly as a lab script would.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Sequence
from statistics import fmean
from typing import Any

from server.engine_session import CancelledError, LoopSession
from server.events import EventBus
from server.loop import ControlLoop
from server.run_kinds import RUN_KINDS, RunParams, execute
from server.run_trace import TraceCollector, trace_path
from server.stages import FaultError, StageError
from server.store import StorageError, Store
from sim.types import POSE_FIELDS

__all__ = ["RunManager", "RunParams", "mean_abs_errors"]

log = logging.getLogger(__name__)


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
        """Hold the stage and start the run's thread; returns the run id."""
        loop = self._loop
        if params.kind not in RUN_KINDS:
            raise ValueError(f"unknown run kind {params.kind!r}; expected one of {RUN_KINDS}")
        with self._lock:
            if self.active_id is not None:
                raise FaultError(f"run {self.active_id} is in progress; cancel it first")
            failing = self._store.write_error
            if failing is not None:  # its points would be lost: run nothing unrecorded
                raise StorageError(f"storage is failing, no run can be recorded: {failing}")
            run_id = self._store.create_run(params.kind, params.to_dict(), source)
            owner = f"run:{run_id}"
            try:
                loop.reserve_for(owner, source)
            except StageError as exc:
                self._store.finish_run(run_id, "failed", str(exc))
                raise
            cancel = threading.Event()
            thread = threading.Thread(
                target=self._execute,
                args=(run_id, owner, params, cancel),
                name=f"run-{run_id}",
                daemon=True,
            )
            self._active = (run_id, thread, cancel)
            thread.start()
        self._bus.publish("run_started", source, run_id=run_id, params=params.to_dict())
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

    def _execute(self, run_id: int, owner: str, p: RunParams, cancel: threading.Event) -> None:
        loop = self._loop
        mode_before = loop.snapshot().mode
        status, message = "completed", None
        trace = TraceCollector(loop)

        def on_point(series: str, idx: int, n: int, record: dict[str, Any]) -> None:
            self._store.add_point(run_id, series, idx, record)
            self._bus.publish("run_progress", owner, run_id=run_id, loop=series, idx=idx, n=n,
                              point=record)  # fmt: skip
            trace.pull()

        try:
            session = LoopSession(loop, owner, cancel)
            self._store.set_result(run_id, execute(session, p, on_point))
        except CancelledError as exc:
            status, message = "cancelled", str(exc)
        except StageError as exc:
            status, message = "cancelled", f"stopped by the stage: {exc}"
        except ValueError as exc:  # a protocol refusing its input (e.g. a fit refused)
            status, message = "failed", str(exc)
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
        attrs = {"run_id": run_id, "kind": p.kind, "params": p.to_dict(), "status": status,
                 "stage": self._loop.stage.info.kind}  # fmt: skip
        try:
            trace.save(trace_path(self._store.path.parent, run_id), attrs)
        except Exception:  # the points are stored already; a lost trace must not lose them
            log.exception("could not write the trace of run %d", run_id)
