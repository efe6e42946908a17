"""Independent computations of one CLI run side by side, in processes forked after the imports.

A CLI process spends ~0.2 s importing numpy and the simulator; a child forked from it
starts with all of that loaded, so splitting a run's independent parts (Table III's open
and closed loop, each on its own fresh stage) across the cores costs a fork, not a start.
Each part computes exactly what it would in turn, so the results are those of the serial
run; only the wall time changes (the CPU time is the same plus the fork, ~10 % measured,
so by default only idle cores are used). Results come back pickled through a pipe.
"""

from __future__ import annotations

import math
import os
import pickle
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any


def cores() -> int:
    """The cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def spare_cores() -> int:
    """Cores beyond this process's own that were idle over the last minute, rounded (the
    load average, which a process just started is not in yet): on a busy machine a fork
    adds CPU time (~10 %, measured) and saves no wall time."""
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):  # no load average here: assume the others are idle
        load = 0.0
    return max(0, math.floor(cores() - 1 - load + 0.5))


def default_jobs(n_parts: int) -> int:
    """One process per part while there are spare cores, else 1 (in turn)."""
    return max(1, min(n_parts, 1 + spare_cores()))


def can_fork() -> bool:
    """True where a fork is safe: POSIX, and no other thread whose locks a child would
    inherit held (a test runner or a server calling the CLI in-process runs serially)."""
    return hasattr(os, "fork") and threading.active_count() == 1


def run_parts(parts: Sequence[Callable[[], Any]], jobs: int) -> list[Any]:
    """Each part's result, in order; up to ``jobs`` run at once (the parent runs one).

    A part that raises raises here (the first, in order); serial with jobs <= 1, one
    part, or where ``can_fork`` says no."""
    if jobs <= 1 or len(parts) <= 1 or not can_fork():
        return [part() for part in parts]
    results: list[Any] = []
    for start in range(0, len(parts), jobs):
        results += _run_batch(parts[start : start + jobs])
    return results


def _run_batch(parts: Sequence[Callable[[], Any]]) -> list[Any]:
    sys.stdout.flush()  # a child exits without flushing: nothing buffered is written twice
    sys.stderr.flush()
    children = [_fork(part) for part in parts[1:]]
    outcomes: list[tuple[bool, Any]] = [_outcome(parts[0])]
    outcomes += [_collect(pid, fd) for pid, fd in children]
    for ok, value in outcomes:
        if not ok:
            raise value
    return [value for _, value in outcomes]


def _outcome(part: Callable[[], Any]) -> tuple[bool, Any]:
    try:
        return True, part()
    except Exception as exc:  # raised in the parent, in order, once all are collected
        return False, exc


def _fork(part: Callable[[], Any]) -> tuple[int, int]:
    """Start ``part`` in a child; (its pid, the read end of its pipe)."""
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: compute, send, leave without the parent's exit handlers
        code = 0
        try:
            os.close(read_fd)
            ok, value = _outcome(part)
            try:
                payload = pickle.dumps((ok, value), pickle.HIGHEST_PROTOCOL)
            except Exception as exc:  # an unpicklable exception: send its text
                payload = pickle.dumps((False, RuntimeError(f"{value!r} ({exc})")))
            with os.fdopen(write_fd, "wb") as pipe:
                pipe.write(payload)
        except BaseException:
            code = 1
        finally:
            os._exit(code)
    os.close(write_fd)
    return pid, read_fd


def _collect(pid: int, read_fd: int) -> tuple[bool, Any]:
    with os.fdopen(read_fd, "rb") as pipe:
        payload = pipe.read()
    _, status = os.waitpid(pid, 0)
    if not payload:
        return False, RuntimeError(f"a forked part died without a result (wait status {status})")
    ok, value = pickle.loads(payload)
    return bool(ok), value
