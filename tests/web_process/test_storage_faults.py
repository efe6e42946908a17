"""Storage faults are loud: a full disk shows in health and on the stream, a run
cannot start unrecorded (JSON 503), and a bad data directory stops start-up, naming it.

The full disk is SQLite's own: ``PRAGMA max_page_count`` pinned to the file's current size
makes every growing write fail with SQLITE_FULL ("database or disk is full"), exactly as a
full filesystem does, without privileges or a mount.
"""

from __future__ import annotations

import argparse
import os
import sqlite3
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.cli import serve
from server.common.events import EventBus
from server.common.store import WAL_LIMIT_BYTES, StorageError, Store, check_data_dir
from server.stage_process.console import StageConsole

POSE = {"x_um": 2.0, "y_um": 1.0, "gamma_urad": -300.0}


def _fill_disk(store: Store) -> None:
    db = store._db
    assert db is not None
    pages = db.execute("PRAGMA page_count").fetchone()[0]
    db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    db.execute(f"PRAGMA max_page_count={pages}")


def _free_disk(store: Store) -> None:
    assert store._db is not None
    store._db.execute("PRAGMA max_page_count=1073741823")


def _flush(client: TestClient) -> None:
    bus: EventBus = client.app.state.stage_service.bus  # type: ignore[attr-defined]
    bus.stop()  # drains the writer's queue into the store, then joins it
    bus.start()


def _spam_events(client: TestClient, n: int = 200) -> None:
    for i in range(n):  # enough rows to need new pages
        r = client.post("/api/move", json={**POSE, "x_um": 2.0 + 0.001 * (i % 2)})
        assert r.is_success


def test_full_disk_is_reported_not_lost_silently(client: TestClient, loop: StageConsole) -> None:
    store: Store = client.app.state.stage_service.store  # type: ignore[attr-defined]
    assert client.get("/api/health").json()["status"] == "ok"
    _fill_disk(store)
    with client.websocket_connect("/ws") as page:
        _spam_events(client)
        _flush(client)
        for _ in range(300):
            msg = page.receive_json()
            if msg["type"] == "event" and msg["data"]["kind"] == "storage_fault":
                break
        else:
            pytest.fail("the page was never told the storage is failing")
    assert "full" in msg["data"]["data"]["message"]
    health = client.get("/api/health").json()
    assert health["status"] == "storage_error"
    assert health["storage"]["ok"] is False
    assert "full" in health["storage"]["error"]
    assert health["storage"]["lost_events"] > 0

    r = client.post("/api/runs", json={"n": 1, "loop": "open"})
    assert r.status_code == 503
    assert r.headers["content-type"] == "application/json"
    assert r.json()["error"] == "StorageError"
    assert client.app.state.stage_service.runs.active_id is None  # type: ignore[attr-defined]
    assert client.post("/api/halt").is_success  # halt never depends on the disk

    _free_disk(store)
    client.post("/api/reset")
    _flush(client)
    assert client.get("/api/health").json()["storage"]["ok"] is True


def test_a_run_whose_points_cannot_be_stored_fails_loudly(client: TestClient) -> None:
    store: Store = client.app.state.stage_service.store  # type: ignore[attr-defined]
    run_id = 0
    real_add = store.add_point

    def remounted_read_only(run: int, loop: str, idx: int, data: Any) -> None:
        assert store._db is not None
        store._db.execute("PRAGMA query_only=1")  # every write now fails: SQLITE_READONLY
        real_add(run, loop, idx, data)

    store.add_point = remounted_read_only  # type: ignore[method-assign]
    run_id = client.post("/api/runs", json={"n": 5, "loop": "open"}).json()["id"]
    active = client.app.state.stage_service.runs._active  # type: ignore[attr-defined]
    assert active.join(30)
    events = [e for e in client.app.state.stage_service.bus.since(0) if e.kind == "run_finished"]  # type: ignore[attr-defined]
    assert events[-1].data["run_id"] == run_id
    assert events[-1].data["status"] == "failed"
    assert "StorageError" in events[-1].data["message"]
    assert client.get("/api/health").json()["status"] == "storage_error"


def test_wal_size_is_limited(tmp_path: Path) -> None:
    store = Store(tmp_path)
    assert store._db is not None
    assert store._db.execute("PRAGMA journal_size_limit").fetchone()[0] == WAL_LIMIT_BYTES
    store.close()
    assert sqlite3.connect(tmp_path / "microstage.sqlite3").execute(
        "PRAGMA journal_mode"
    ).fetchone() == ("wal",)


def test_missing_data_dir_with_its_parent_is_refused(tmp_path: Path) -> None:
    target = tmp_path / "unmounted" / "data"
    with pytest.raises(StorageError, match=str(target)):
        check_data_dir(target)
    assert not target.parent.exists()  # nothing created elsewhere
    check_data_dir(tmp_path / "data")  # only the last component missing: created
    assert (tmp_path / "data").is_dir()


def test_unwritable_data_dir_is_refused(tmp_path: Path) -> None:
    # /proc/self refuses new files even to root, where chmod would not stop a write.
    with pytest.raises(StorageError, match=r"/proc/self.* is not writable"):
        check_data_dir(Path("/proc/self"))
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        with pytest.raises(StorageError, match="not writable"):
            check_data_dir(ro)


def _serve_args(data_dir: Path) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    serve.add_arguments(parser)
    return parser.parse_args(["--data-dir", str(data_dir), "--no-3d"])


@pytest.mark.parametrize("bad", [Path("/proc/self"), Path("/nonexistent-parent/data")])
def test_serve_stops_before_the_banner_naming_the_path(
    bad: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from server.web_process import http_server as web_server

    monkeypatch.setattr(web_server.ConsoleServer, "run", lambda *a, **k: pytest.fail("served"))
    monkeypatch.setattr(serve.Supervisor, "run", lambda *a, **k: pytest.fail("supervised"))
    assert serve.main(_serve_args(bad)) == 2
    out, err = capsys.readouterr()
    assert str(bad) in err
    assert "open http" not in out
