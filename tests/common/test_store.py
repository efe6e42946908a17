"""The SQLite store: runs, points, events, CSV; and a crash (SIGKILL) mid-run, then a restart."""

from __future__ import annotations

import csv
import io
import os
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest

from server.common.store import Store
from tests.console_fixtures import Served, serve_console

POINT = {
    "desired": {"x_um": 1.0, "y_um": 2.0, "gamma_urad": -300.0},
    "measured": {"x_um": 1.01, "y_um": 1.99, "gamma_urad": -300.2},
    "settled": True,
    "t_s": 0.5,
}


def test_points_are_kept_in_order_and_exported_as_csv(tmp_path: Path) -> None:
    store = Store(tmp_path)
    run_id = store.create_run("random_points", {"n": 2, "seed": 1, "loop": "both"}, "test")
    for loop, idx in (("open", 0), ("open", 1), ("closed", 0)):
        store.add_point(run_id, loop, idx, {**POINT, "t_s": float(idx)})
    store.finish_run(run_id, "completed")
    rec = store.run(run_id)
    assert rec is not None
    assert rec.status == "completed"
    assert rec.finished_s is not None
    assert [(p["loop"], p["idx"]) for p in store.points(run_id)] == [
        ("open", 0),
        ("open", 1),
        ("closed", 0),
    ]
    rows = list(csv.DictReader(io.StringIO(store.points_csv(run_id))))
    assert len(rows) == 3
    assert float(rows[0]["desired_gamma_urad"]) == -300.0
    assert float(rows[2]["measured_x_um"]) == 1.01
    assert rows[1]["loop"] == "open"
    store.close()


def test_a_point_twice_is_refused(tmp_path: Path) -> None:
    store = Store(tmp_path)
    run_id = store.create_run("random_points", {"n": 1}, "test")
    store.add_point(run_id, "open", 0, POINT)
    with pytest.raises(Exception, match="UNIQUE"):
        store.add_point(run_id, "open", 0, POINT)
    store.close()


def test_wal_mode_and_events(tmp_path: Path) -> None:
    store = Store(tmp_path)
    store.append_events([(1.0, "move", "rest:a", {"x_um": 1.0}), (2.0, "halt", "rest:b", {})])
    assert [e["kind"] for e in store.events()] == ["halt", "move"]
    assert store.events()[1]["data"] == {"x_um": 1.0}
    store.close()
    import sqlite3

    with sqlite3.connect(tmp_path / "microstage.sqlite3") as db:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


@contextmanager
def serve(data_dir: Path) -> Iterator[Served]:
    """``microstage serve`` in a subprocess on a free port, until the block ends."""
    with serve_console(data_dir, up=("ok", "halted")) as console:
        yield console


@pytest.mark.slow
def test_crash_mid_run_keeps_settled_points_and_marks_the_run(tmp_path: Path) -> None:
    with serve(tmp_path) as console:
        proc, url = console.proc, console.url
        run_id = httpx.post(f"{url}/api/runs", json={"n": 100, "loop": "both"}).json()["id"]
        deadline = time.monotonic() + 30
        while (done := httpx.get(f"{url}/api/runs/{run_id}").json()["points_done"]) < 2:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    store = Store(tmp_path)  # what the next start does first
    rec = store.run(run_id)
    assert rec is not None
    assert rec.status == "interrupted"
    assert len(store.points(run_id)) >= done
    store.close()
    assert (tmp_path / "traces" / f"run-{run_id}.spool").is_file()  # its trace so far, spooled
    with serve(tmp_path) as console:
        url = console.url  # and the restarted server reports it so, with its trace
        body = httpx.get(f"{url}/api/runs/{run_id}").json()
        assert body["status"] == "interrupted"
        assert body["points_done"] >= done
        trace = httpx.get(f"{url}/api/runs/{run_id}/trace.h5")
        assert trace.status_code == 200, trace.text
    import io

    import h5py

    with h5py.File(io.BytesIO(trace.content)) as f:
        assert f.attrs["status"] == "interrupted"
        assert f.attrs["run_id"] == run_id
        assert len(f["trace"]["t_s"]) > 0


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_shuts_down_cleanly(tmp_path: Path, sig: signal.Signals) -> None:
    with serve(tmp_path) as console:
        httpx.post(f"{console.url}/api/move", json={"x_um": 1, "y_um": 0, "gamma_urad": -300})
        console.proc.send_signal(sig)
        console.proc.wait(timeout=15)
        out = console.output()
        # uvicorn re-raises the signal after its orderly shutdown, as a process should.
        assert console.proc.returncode in (0, -sig), out
    assert "shut down: both processes stopped, the device holds its targets" in out
    store = Store(tmp_path)
    kinds = [e["kind"] for e in store.events()]
    assert kinds[:2] == ["server_stop", "move"]  # the event log was flushed before closing
    store.close()
