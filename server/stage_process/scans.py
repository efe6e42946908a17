"""Scans on the live stage: held like a run, followed by the loop or by the device, recorded.

A scan holds the stage as a run does (``run:scan-<id>``: other clients' motion is refused,
a halt never is, and a halt stops it at once). Its path was verified by the web process
against the kinematics version, stroke and rate it names (``server.common.scan_plan``); a
scan asked against another version is refused here before anything moves. Its thread
then closes or opens the loop as asked, moves to the path's start point to point, settles
(``settle_s``: the closed loop's estimate converges at rest) and hands the path to its
plan's executor: ``scan_stream`` (the loop streams it into the control law) or
``scan_wave`` (a GCS controller's wave generator plays it). Progress goes out as
``scan_progress`` events (at most every ``PROGRESS_S``) and into the store; at the end the
samples covered are judged per line (``scan_record``) and written as HDF5 and CSV, and the
loop mode is put back.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from server.common.errors import FaultError, StageError
from server.common.events import EventBus
from server.common.scan_plan import MAX_SCAN_S, plan_scan
from server.common.scan_specs import ScanIn
from server.common.store import StorageError, Store, scan_files
from server.gcs.errors import GCSError
from server.stage_process.console import StageConsole
from server.stage_process.job_slot import JobSlot
from server.stage_process.scan_record import Followed, ScanJob, TickTrace, result, write_files
from server.stage_process.scan_stream import stream
from server.stage_process.scan_wave import check_wave, wave
from server.stage_process.session import CancelledError, LoopSession
from sim.models import QuadraticModel
from sim.scan import Trajectory, build_path, sample
from sim.types import FloatArray, Pose

__all__ = ["ScanManager"]
log = logging.getLogger(__name__)
PROGRESS_S = 0.25
_ARRIVE_S = 5.0  # loop time the move to the path's start may take


class ScanManager:
    """Starts, tracks and stops scans; at most one at a time (and never beside a run)."""

    def __init__(self, console: StageConsole, store: Store, bus: EventBus) -> None:
        self._console, self._store, self._bus = console, store, bus
        self._lock = threading.Lock()
        self._active = JobSlot()

    @property
    def active_id(self) -> int | None:
        return self._active.active_id

    def start(self, body: ScanIn, source: str, kinematics_version: int) -> int:
        """Hold the stage and start the scan's thread; its id. Refused (FaultError) when
        another scan is in progress or the kinematics changed since the web verified."""
        console = self._console
        version = console.loop.kinematics_version
        if kinematics_version != version:
            raise FaultError(
                f"the kinematics changed (version {version}, the path was verified against "
                f"{kinematics_version}): verify it again"
            )
        plan = plan_scan(console.stage.info, console.rate_hz)
        path = build_path(body.to_spec())
        if path.duration_s > MAX_SCAN_S:  # before its arrays are allocated
            raise ValueError(f"the path lasts {path.duration_s:.1f} s, more than the "
                             f"{MAX_SCAN_S:g} s the console records: fewer lines or a faster "
                             "line rate")  # fmt: skip
        trajectory = sample(path, plan.rate_hz)
        if plan.method == "wave":
            try:
                check_wave(console.stage, len(trajectory), plan.rate_hz)
            except GCSError as exc:
                raise FaultError(f"the controller's wave generator: {exc}") from exc
        with self._lock:
            if self.active_id is not None:
                raise FaultError(f"scan {self.active_id} is in progress; stop it first")
            failing = self._store.write_error
            if failing is not None:
                raise StorageError(f"storage is failing, no scan can be recorded: {failing}")
            scan_id = self._store.create_scan(body.params(), source, console.stage.info.kind)
            owner = f"run:scan-{scan_id}"
            try:
                console.reserve_for(owner, source)
            except StageError as exc:
                self._store.finish_scan(scan_id, "failed", str(exc), None)
                raise
            reference = _reference(console, body, trajectory)
            job = ScanJob(scan_id, owner, body, plan, trajectory, reference, threading.Event(),
                          self._reporter(scan_id, trajectory))  # fmt: skip
            thread = threading.Thread(target=self._execute, args=(job,), name=f"scan-{scan_id}",
                                      daemon=True)  # fmt: skip
            self._active.hold(scan_id, thread, job.cancel)
            thread.start()
        self._bus.publish("scan_started", source, scan_id=scan_id, params=body.params(),
                          plan=plan.to_dict(), samples=len(trajectory))  # fmt: skip
        return scan_id

    def stop(self, scan_id: int, source: str) -> bool:
        """Ask the scan to end where it is (the stage holds there); False if not running."""
        if not self._active.ask_to_end(scan_id):
            return False
        self._bus.publish("scan_stop", source, scan_id=scan_id)
        return True

    def shutdown(self, timeout_s: float = 5.0) -> None:
        self._active.end(timeout_s)

    def _reporter(self, scan_id: int, traj: Trajectory) -> Callable[[str, float], None]:
        last: dict[str, Any] = {"s": 0.0, "phase": ""}

        def report(phase: str, fraction: float) -> None:
            now = time.monotonic()
            if phase == last["phase"] and now - last["s"] < PROGRESS_S and fraction < 1.0:
                return
            last["s"], last["phase"] = now, phase
            k = min(len(traj) - 1, int(fraction * (len(traj) - 1)))
            doc = {"phase": phase, "fraction": round(fraction, 4),
                   "line": traj.segments[int(traj.segment[k])].line}  # fmt: skip
            with contextlib.suppress(StorageError):
                self._store.set_scan_progress(scan_id, doc)
            self._bus.publish("scan_progress", f"run:scan-{scan_id}", scan_id=scan_id, **doc)

        return report

    def _execute(self, job: ScanJob) -> None:
        console = self._console
        mode_before = console.snapshot().mode
        trace = TickTrace(console)
        followed: Followed | None = None
        status, message = "failed", None
        try:
            followed = self._follow(job, trace)
            status, message = followed.status, followed.message
        except CancelledError as exc:
            status, message = "cancelled", str(exc)
        except StageError as exc:
            status, message = "cancelled", f"stopped by the stage: {exc}"
        except (ValueError, GCSError) as exc:
            status, message = "failed", str(exc)
        except Exception as exc:
            log.exception("scan %d failed", job.scan_id)
            message = f"{type(exc).__name__}: {exc}"
        finally:
            with contextlib.suppress(StageError):
                console.set_mode(mode_before, job.owner)
            console.release(job.owner)
            outcome = self._keep(job, followed, status, trace)
            try:
                self._store.finish_scan(job.scan_id, status, message, outcome)
            except StorageError:
                log.exception("scan %d: could not record its end (%s)", job.scan_id, status)
            summary = None if outcome is None else outcome.get("summary")
            self._bus.publish("scan_finished", job.owner, scan_id=job.scan_id, status=status,
                              message=message, summary=summary)  # fmt: skip

    def _follow(self, job: ScanJob, trace: TickTrace) -> Followed:
        console = self._console
        session = LoopSession(console, job.owner, job.cancel)
        session.set_mode(job.body.loop)
        job.progress("moving to start", 0.0)
        start = Pose(*(float(v) for v in job.trajectory.position[0]))
        if not session.wait_on_target(session.move(start), _ARRIVE_S):
            raise FaultError(f"the stage did not reach the path's start {tuple(start)}")
        session.dwell(job.body.settle_s)
        if job.plan.method == "wave":
            try:
                return wave(console, job, trace)
            except GCSError as exc:
                raise FaultError(f"the controller's wave generator: {exc}") from exc
        return stream(console, job, trace)

    def _keep(
        self, job: ScanJob, f: Followed | None, status: str, trace: TickTrace
    ) -> dict[str, Any] | None:
        """Judge and write what was followed; the stored result (None: nothing was)."""
        if f is None or f.samples == 0:
            return None
        try:
            out = {**result(job.trajectory, f), "method": job.plan.method}
        except ValueError as exc:  # nothing to judge (e.g. stopped in the run-up)
            out = {"samples": f.samples, "summary": None, "lines": [], "why": str(exc)}
        attrs = {"scan_id": job.scan_id, "params": job.body.params(), "plan": job.plan.to_dict(),
                 "status": status, "stage": self._console.stage.info.kind,
                 "rate_hz": job.plan.rate_hz, "summary": out.get("summary")}  # fmt: skip
        try:
            write_files(scan_files(self._store.path.parent, job.scan_id), job.trajectory, f,
                        attrs, trace)  # fmt: skip
        except Exception:  # the summary is kept; a lost file must not lose it
            log.exception("could not write the files of scan %d", job.scan_id)
        return out


def _reference(console: StageConsole, body: ScanIn, traj: Trajectory) -> FloatArray:
    """What the law is streamed: the path's poses, or in open loop with a quadratic
    calibration their law-space goals J·F⁻¹(p), as a point-to-point setpoint has (its
    velocity and acceleration differ from the path's by the quadratic part's, a few nm of
    feed-forward)."""
    model = console.kinematics.exact
    if body.loop == "open" and isinstance(model, QuadraticModel):
        return np.asarray(model.inverse(traj.position) @ np.asarray(model.linear).T)
    return traj.position
