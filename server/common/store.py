"""The SQLite store (stdlib ``sqlite3``, WAL) under the data directory.

Tables: ``runs`` and their ``points`` (each point committed as soon as it settles, so a
crash loses nothing completed), ``scans`` (a scan's parameters, progress and, once it
ends, its summary and lines; its samples are files beside it: ``scan_files``) and
``events`` (moves, loop changes, halts, faults, with wall time and client). A run or scan
still marked running when the store opens was interrupted by a crash and is marked so.
One connection shared by threads behind a lock: writes are small and rare next to
SQLite's speed.

Storage faults are loud: a data directory that is missing (with its parent) or read-only
fails at start-up naming the path (``check_data_dir``); a write that fails later (disk
full, read-only remount) raises ``StorageError`` and is remembered (``write_error``, the
count of lost event rows) until a write succeeds again, for ``/api/health`` to report.
The WAL is truncated back to ``WAL_LIMIT_BYTES`` after each checkpoint.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import os
import sqlite3
import tempfile
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

DB_NAME = "microstage.sqlite3"
WAL_LIMIT_BYTES = 16 * 1024 * 1024

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    kind TEXT NOT NULL,
    params TEXT NOT NULL,
    status TEXT NOT NULL,
    source TEXT NOT NULL,
    created_s REAL NOT NULL,
    finished_s REAL,
    message TEXT
);
CREATE TABLE IF NOT EXISTS points (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    idx INTEGER NOT NULL,
    loop TEXT NOT NULL,
    data TEXT NOT NULL,
    PRIMARY KEY (run_id, loop, idx)
);
CREATE TABLE IF NOT EXISTS run_results (
    run_id INTEGER PRIMARY KEY REFERENCES runs(id),
    data TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS scans (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    params TEXT NOT NULL,
    status TEXT NOT NULL,
    source TEXT NOT NULL,
    stage TEXT NOT NULL,
    created_s REAL NOT NULL,
    finished_s REAL,
    message TEXT,
    progress TEXT NOT NULL,
    result TEXT
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    wall_s REAL NOT NULL,
    kind TEXT NOT NULL,
    source TEXT NOT NULL,
    data TEXT NOT NULL
);
"""

RUN_STATUSES = ("running", "completed", "cancelled", "failed", "interrupted")


def trace_path(data_dir: Path, run_id: int) -> Path:
    """Where run ``run_id``'s servo-rate trace (HDF5) lives beside the database."""
    return data_dir / "traces" / f"run-{run_id}.h5"


class StorageError(Exception):
    """The data directory or database cannot be written: nothing can be recorded."""


def check_data_dir(data_dir: Path) -> None:
    """Create ``data_dir`` if only it is missing, then prove it writable; else StorageError.

    A missing parent is not created: a typo or an unmounted disk must not silently put
    the lab's records somewhere else.
    """
    path = data_dir.absolute()
    if not path.exists():
        if not path.parent.is_dir():
            raise StorageError(f"data directory {path} is missing, and so is {path.parent}")
        try:
            path.mkdir()
        except OSError as exc:
            raise StorageError(f"data directory {path} cannot be created: {exc}") from exc
    if not path.is_dir():
        raise StorageError(f"data directory {path} is not a directory")
    try:
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise StorageError(f"data directory {path} is not writable: {exc}") from exc
    db = path / DB_NAME
    if db.exists() and not os.access(db, os.W_OK):
        raise StorageError(f"database {db} is read-only")


@dataclass(frozen=True)
class RunRecord:
    """A run as stored: its parameters are the request that started it."""

    id: int
    kind: str
    params: dict[str, Any]
    status: str
    source: str
    created_s: float
    finished_s: float | None
    message: str | None


class Store:
    """Runs, points and the event log in one SQLite file."""

    def __init__(self, data_dir: Path, writer: bool = True) -> None:
        check_data_dir(data_dir)
        self.path = data_dir / DB_NAME
        self._lock = threading.Lock()
        self.write_error: str | None = None  # the last write's failure, until one succeeds
        self.lost_events = 0
        self._db: sqlite3.Connection | None = sqlite3.connect(
            self.path, check_same_thread=False, isolation_level=None
        )
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.execute(f"PRAGMA journal_size_limit={WAL_LIMIT_BYTES}")
        self._db.executescript(_SCHEMA)
        if not writer:  # a reader (the web process) must not judge the writer's runs
            return
        n = self._exec(
            "UPDATE runs SET status='interrupted', message='the server stopped during the run'"
            " WHERE status='running'"
        ).rowcount
        n += self._exec(
            "UPDATE scans SET status='interrupted', message='the server stopped during the scan'"
            " WHERE status='running'"
        ).rowcount
        if n:
            log.warning("marked %d run(s) or scan(s) interrupted by an earlier crash", n)

    @contextmanager
    def _conn(self) -> Iterator[sqlite3.Connection]:
        with self._lock:
            if self._db is None:
                raise RuntimeError("the store is closed")
            yield self._db

    def _exec(self, sql: str, args: Sequence[Any] = ()) -> sqlite3.Cursor:
        with self._conn() as db:
            return db.execute(sql, args)

    def _write(self, sql: str, args: Sequence[Any] = ()) -> sqlite3.Cursor:
        """One autocommitted write; a failure is remembered and raised as StorageError."""
        with self._writing():
            return self._exec(sql, args)

    @contextmanager
    def _writing(self, rows: int = 0) -> Iterator[None]:
        try:
            yield
        except sqlite3.Error as exc:
            self.lost_events += rows
            self.write_error = f"{self.path}: {exc}"
            log.error("storage write failed: %s", self.write_error)
            raise StorageError(f"cannot write {self.path}: {exc}") from exc
        self.write_error = None

    def _query(self, sql: str, args: Sequence[Any] = ()) -> list[tuple[Any, ...]]:
        with self._conn() as db:
            return db.execute(sql, args).fetchall()

    def close(self) -> None:
        with self._lock:
            if self._db is not None:
                self._db.close()
                self._db = None

    # --- events ---------------------------------------------------------------

    def append_events(self, rows: Sequence[tuple[float, str, str, Mapping[str, Any]]]) -> None:
        """Append (wall_s, kind, source, data) rows in one transaction."""
        encoded = [(w, k, s, json.dumps(d, allow_nan=False)) for w, k, s, d in rows]
        with self._writing(len(rows)), self._conn() as db:
            db.execute("BEGIN")
            try:
                db.executemany(
                    "INSERT INTO events (wall_s, kind, source, data) VALUES (?, ?, ?, ?)", encoded
                )
                db.execute("COMMIT")
            except sqlite3.Error:
                if db.in_transaction:
                    db.execute("ROLLBACK")
                raise

    def events(self, limit: int = 100) -> list[dict[str, Any]]:
        """The latest events, newest first."""
        rows = self._query(
            "SELECT id, wall_s, kind, source, data FROM events ORDER BY id DESC LIMIT ?",
            (limit,),
        )
        return [
            {"id": i, "wall_s": w, "kind": k, "source": s, "data": json.loads(d)}
            for i, w, k, s, d in rows
        ]

    # --- runs -----------------------------------------------------------------

    def create_run(self, kind: str, params: Mapping[str, Any], source: str) -> int:
        cur = self._write(
            "INSERT INTO runs (kind, params, status, source, created_s) VALUES (?, ?, ?, ?, ?)",
            (kind, json.dumps(params), "running", source, time.time()),
        )
        assert cur.lastrowid is not None
        return cur.lastrowid

    def finish_run(self, run_id: int, status: str, message: str | None = None) -> None:
        if status not in RUN_STATUSES:
            raise ValueError(f"unknown run status {status!r}")
        self._write(
            "UPDATE runs SET status=?, finished_s=?, message=? WHERE id=?",
            (status, time.time(), message, run_id),
        )

    def add_point(self, run_id: int, loop: str, idx: int, data: Mapping[str, Any]) -> None:
        """Persist one settled point at once (autocommit), so a crash cannot lose it."""
        self._write(
            "INSERT INTO points (run_id, idx, loop, data) VALUES (?, ?, ?, ?)",
            (run_id, idx, loop, json.dumps(data, allow_nan=False)),
        )

    def set_result(self, run_id: int, result: Mapping[str, Any]) -> None:
        """A finished run's result (a fit, a sweep's curves, step metrics), JSON."""
        self._write(
            "INSERT OR REPLACE INTO run_results (run_id, data) VALUES (?, ?)",
            (run_id, json.dumps(result, allow_nan=False)),
        )

    def result(self, run_id: int) -> dict[str, Any] | None:
        rows = self._query("SELECT data FROM run_results WHERE run_id=?", (run_id,))
        return dict(json.loads(rows[0][0])) if rows else None

    def run(self, run_id: int) -> RunRecord | None:
        rows = self._query(
            "SELECT id, kind, params, status, source, created_s, finished_s, message"
            " FROM runs WHERE id=?",
            (run_id,),
        )
        return _record(rows[0]) if rows else None

    def runs(self, limit: int = 100) -> list[RunRecord]:
        rows = self._query(
            "SELECT id, kind, params, status, source, created_s, finished_s, message"
            " FROM runs ORDER BY id DESC LIMIT ?",
            (limit,),
        )
        return [_record(r) for r in rows]

    def points(self, run_id: int) -> list[dict[str, Any]]:
        """The run's points in the order they were taken: open loop first, then closed."""
        rows = self._query(
            "SELECT loop, idx, data FROM points WHERE run_id=? ORDER BY rowid", (run_id,)
        )
        return [{"loop": lp, "idx": i, **json.loads(d)} for lp, i, d in rows]

    def count_points(self, run_id: int) -> int:
        rows = self._query("SELECT COUNT(*) FROM points WHERE run_id=?", (run_id,))
        return int(rows[0][0])

    def points_csv(self, run_id: int) -> str:
        """The run's points as CSV, one flat column per unit-suffixed field."""
        flat = [_flatten(p) for p in self.points(run_id)]
        columns: list[str] = []
        for row in flat:
            columns.extend(c for c in row if c not in columns)
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=columns or ["loop", "idx"], lineterminator="\n")
        writer.writeheader()
        writer.writerows(flat)
        return buf.getvalue()

    # --- scans ----------------------------------------------------------------

    def create_scan(self, params: Mapping[str, Any], source: str, stage: str) -> int:
        cur = self._write(
            "INSERT INTO scans (params, status, source, stage, created_s, progress)"
            " VALUES (?, 'running', ?, ?, ?, '{}')",
            (json.dumps(params), source, stage, time.time()),
        )
        assert cur.lastrowid is not None
        return cur.lastrowid

    def set_scan_progress(self, scan_id: int, progress: Mapping[str, Any]) -> None:
        self._write("UPDATE scans SET progress=? WHERE id=?", (json.dumps(progress), scan_id))

    def finish_scan(
        self, scan_id: int, status: str, message: str | None, result: Mapping[str, Any] | None
    ) -> None:
        """A scan's end: its status and, when it recorded anything, its summary and lines."""
        if status not in RUN_STATUSES:
            raise ValueError(f"unknown scan status {status!r}")
        doc = None if result is None else json.dumps(result, allow_nan=False)
        self._write(
            "UPDATE scans SET status=?, finished_s=?, message=?, result=? WHERE id=?",
            (status, time.time(), message, doc, scan_id),
        )

    def scan(self, scan_id: int) -> dict[str, Any] | None:
        rows = self._query(f"SELECT {_SCAN_COLUMNS} FROM scans WHERE id=?", (scan_id,))
        return _scan(rows[0]) if rows else None

    def scans(self, limit: int = 100) -> list[dict[str, Any]]:
        """Scans newest first, without their lines (``scan`` has them)."""
        rows = self._query(f"SELECT {_SCAN_COLUMNS} FROM scans ORDER BY id DESC LIMIT ?", (limit,))
        return [{**_scan(r), "lines": []} for r in rows]


def scan_files(data_dir: Path, scan_id: int) -> tuple[Path, Path]:
    """Where scan ``scan_id``'s samples live beside the database: (HDF5, CSV)."""
    base = data_dir / "traces" / f"scan-{scan_id}"
    return base.with_suffix(".h5"), base.with_suffix(".csv")


_SCAN_COLUMNS = (
    "id, params, status, source, stage, created_s, finished_s, message, progress, result"
)


def _scan(row: tuple[Any, ...]) -> dict[str, Any]:
    i, params, status, source, stage, created, finished, message, progress, result = row
    done = json.loads(result) if result else {}
    return {
        "id": i, "status": status, "params": json.loads(params), "source": source,
        "stage": stage, "created_s": created, "finished_s": finished, "message": message,
        "progress": json.loads(progress), "summary": done.get("summary"),
        "lines": done.get("lines", []), "method": done.get("method"),
        "samples": done.get("samples"), "skipped": done.get("skipped"),
    }  # fmt: skip


def _record(row: tuple[Any, ...]) -> RunRecord:
    i, kind, params, status, source, created, finished, message = row
    return RunRecord(i, kind, json.loads(params), status, source, created, finished, message)


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"desired": {"x_um": 1}} -> {"desired_x_um": 1}."""
    out: dict[str, Any] = {}
    for key, value in d.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(_flatten(value, f"{name}_"))
        else:
            out[name] = value
    return out
