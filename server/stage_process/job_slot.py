"""The one run or scan in progress: its id, its thread and the event that ends it.

Runs (``server.stage_process.runs``) and scans (``server.stage_process.scans``) each hold
the stage from a thread of their own, one at a time; this is what both keep of it.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass


@dataclass(frozen=True)
class Job:
    job_id: int
    thread: threading.Thread
    cancel: threading.Event


class JobSlot:
    """At most one job; set before its thread starts, read from any thread."""

    def __init__(self) -> None:
        self._job: Job | None = None

    def hold(self, job_id: int, thread: threading.Thread, cancel: threading.Event) -> None:
        self._job = Job(job_id, thread, cancel)

    @property
    def active_id(self) -> int | None:
        """The job in progress (its thread alive), else None."""
        job = self._job
        return job.job_id if job is not None and job.thread.is_alive() else None

    def ask_to_end(self, job_id: int) -> bool:
        """Set job ``job_id``'s cancel event; False when that job is not in progress."""
        job = self._job
        if job is None or job.job_id != job_id or not job.thread.is_alive():
            return False
        job.cancel.set()
        return True

    def join(self, timeout_s: float) -> bool:
        """Wait for the job's thread to end on its own; True once no job is in progress."""
        job = self._job
        if job is not None:
            job.thread.join(timeout=timeout_s)
        return self.active_id is None

    def end(self, timeout_s: float) -> None:
        """Ask the job in progress to end and wait for its thread (at shutdown)."""
        job = self._job
        if job is not None:
            job.cancel.set()
            job.thread.join(timeout=timeout_s)
