"""Runs of the paper's protocols on the live stage, in real time
(``server.stage_process.run_kinds``).

A run holds the stage (other clients' moves are refused, a halt is not), runs its kind's
protocol from ``sim.engine`` and persists each point as soon as it settles,
so the operator watches it fill and a crash loses nothing completed. It runs in its own
thread, which only calls the loop's public API, exactly as a lab script would.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from typing import Any

from server.common.errors import FaultError, StageError
from server.common.events import EventBus
from server.common.run_specs import RunSpecModel
from server.common.store import StorageError, Store, trace_path
from server.stage_process.console import StageConsole
from server.stage_process.job_slot import JobSlot
from server.stage_process.run_kinds import execute
from server.stage_process.run_trace import TraceCollector, spool_path
from server.stage_process.session import CancelledError, LoopSession

__all__ = ["RunManager"]

log = logging.getLogger(__name__)


class RunManager:
    """Starts, tracks and cancels runs; at most one at a time."""

    def __init__(self, loop: StageConsole, store: Store, bus: EventBus) -> None:
        self._loop = loop
        self._store = store
        self._bus = bus
        self._lock = threading.Lock()
        self._active = JobSlot()

    @property
    def active_id(self) -> int | None:
        return self._active.active_id

    def start(self, params: RunSpecModel, source: str) -> int:
        """Hold the stage and start the run's thread; returns the run id."""
        loop = self._loop
        with self._lock:
            if self.active_id is not None:
                raise FaultError(f"run {self.active_id} is in progress; cancel it first")
            failing = self._store.write_error
            if failing is not None:  # its points would be lost: run nothing unrecorded
                raise StorageError(f"storage is failing, no run can be recorded: {failing}")
            run_id = self._store.create_run(params.kind, params.model_dump(mode="json"), source)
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
            self._active.hold(run_id, thread, cancel)
            thread.start()
        self._bus.publish(
            "run_started", source, run_id=run_id, params=params.model_dump(mode="json")
        )
        return run_id

    def cancel(self, run_id: int, source: str) -> bool:
        """Ask the run to stop after the current point; False when it is not running."""
        if not self._active.ask_to_end(run_id):
            return False
        self._bus.publish("run_cancel", source, run_id=run_id)
        return True

    def stop(self, timeout_s: float = 5.0) -> None:
        """Cancel the active run and join its thread (at shutdown)."""
        self._active.end(timeout_s)

    def _execute(self, run_id: int, owner: str, p: RunSpecModel, cancel: threading.Event) -> None:
        loop = self._loop
        mode_before = loop.snapshot().mode
        status, message = "completed", None
        data_dir = self._store.path.parent
        trace = TraceCollector(loop, spool_path(data_dir, run_id), self._attrs(run_id, p))

        def on_point(series: str, idx: int, n: int, record: dict[str, Any]) -> None:
            self._store.add_point(run_id, series, idx, record)
            self._bus.publish("run_progress", owner, run_id=run_id, loop=series, idx=idx, n=n,
                              point=record)  # fmt: skip
            try:
                trace.pull()
            except OSError:  # the point is stored; its stretch of trace is what is lost
                log.exception("run %d: could not spool its trace", run_id)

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

    def _attrs(self, run_id: int, p: RunSpecModel) -> dict[str, Any]:
        return {"run_id": run_id, "kind": p.kind, "params": p.model_dump(mode="json"),
                "stage": self._loop.stage.info.kind}  # fmt: skip

    def _save_trace(self, trace: TraceCollector, run_id: int, p: RunSpecModel, status: str) -> None:
        try:
            trace.save(trace_path(self._store.path.parent, run_id), {"status": status})
        except Exception:  # the points are stored already; a lost trace must not lose them
            log.exception("could not write the trace of run %d", run_id)
