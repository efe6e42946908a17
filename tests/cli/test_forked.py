"""Loop modes in forked processes: the serial run's results, bit for bit, and its errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

import pytest

from server.cli import forked
from sim.experiments.random_points import merge, random_points


def _pid_and(value: int) -> tuple[int, int]:
    return os.getpid(), value


# The fork path runs in a fresh interpreter: pytest's process may hold threads (then
# run_parts runs serially, and a child's os._exit would end the test run).
_FORK_CHECKS = """
import os, sys
from server.cli import forked
assert forked.can_fork()
pid = lambda v: (os.getpid(), v)
results = forked.run_parts([lambda v=v: pid(v) for v in range(5)], jobs=2)
assert [v for _, v in results] == list(range(5)), results
pids = [p for p, _ in results]
assert pids[0] == pids[2] == pids[4] == os.getpid(), pids  # the parent runs a batch's first
assert len({pids[1], pids[3], os.getpid()}) == 3, pids  # the others ran in two children
def fails(): raise ValueError("part two failed")
try:
    forked.run_parts([lambda: 1, fails], jobs=2)
except ValueError as exc:
    assert "part two failed" in str(exc)
else:
    raise AssertionError("a child's exception was lost")
try:
    forked.run_parts([lambda: 1, lambda: os._exit(3)], jobs=2)
except RuntimeError as exc:
    assert "died without a result" in str(exc)
else:
    raise AssertionError("a dead child gave a result")
print("ok")
"""


def test_parts_run_in_children_and_errors_come_back() -> None:
    done = subprocess.run(
        [sys.executable, "-c", _FORK_CHECKS], capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["ok"]


def test_serial_with_one_job() -> None:
    assert forked.run_parts([lambda: _pid_and(1), lambda: _pid_and(2)], jobs=1) == [
        (os.getpid(), 1),
        (os.getpid(), 2),
    ]


@pytest.mark.parametrize(
    ("n_cores", "load", "parts", "jobs"),
    [(2, 0.2, 2, 2), (2, 0.6, 2, 1), (2, 3.0, 2, 1), (8, 1.0, 2, 2), (8, 1.0, 9, 7),
     (1, 0.0, 2, 1), (4, 0.0, 1, 1)],
)  # fmt: skip
def test_default_jobs_use_the_idle_cores(
    monkeypatch: pytest.MonkeyPatch, n_cores: int, load: float, parts: int, jobs: int
) -> None:
    monkeypatch.setattr(forked, "cores", lambda: n_cores)
    monkeypatch.setattr(os, "getloadavg", lambda: (load, load, load))
    assert forked.default_jobs(parts) == jobs


def test_no_fork_beside_other_threads() -> None:
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        assert not forked.can_fork()
        assert forked.run_parts([lambda: _pid_and(1), lambda: _pid_and(2)], jobs=2) == [
            (os.getpid(), 1),
            (os.getpid(), 2),
        ]
    finally:
        stop.set()
        t.join()


def test_modes_apart_merge_into_the_run_of_both() -> None:
    both = random_points(7, 3, settle_s=0.05)
    apart = merge([random_points(7, 3, (m,), settle_s=0.05) for m in ("open", "closed")])
    assert apart == both
    with pytest.raises(ValueError, match="given twice"):
        merge([both, both])
    with pytest.raises(ValueError, match="different points"):
        merge([random_points(2, 1, ("open",), settle_s=0.05),
               random_points(2, 2, ("closed",), settle_s=0.05)])  # fmt: skip


def _cli_json(*argv: str) -> dict[str, object]:
    cmd = [sys.executable, "-m", "server.cli", "experiment", "random-points", "--json", *argv]
    out: dict[str, object] = json.loads(
        subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    )
    out.pop("wall_s")
    return out


def test_the_cli_gives_the_serial_results_from_two_processes() -> None:
    args = ("--n", "20", "--seed", "4", "--settle-s", "0.1")
    assert _cli_json(*args, "--jobs", "2") == _cli_json(*args, "--jobs", "1")


def test_jobs_must_not_be_negative(capsys: pytest.CaptureFixture[str]) -> None:
    from server.cli import main

    assert main(["experiment", "random-points", "--n", "1", "--jobs", "-1"]) == 2
    assert "--jobs must be 0" in capsys.readouterr().err
