"""A run's full servo-rate trace, kept as HDF5 beside the SQLite store (MATLAB and h5py read it).

The run pulls the recorder's rows after every point it visits, so a run longer than the
recorder's minute loses nothing, and appends them at once to a spool beside the store
(``traces/run-<id>.spool``: raw float64 rows, their columns in ``.spool.json``). At the run's
end the spool becomes ``traces/run-<id>.h5`` with one dataset per column (named with its
unit) and the run's parameters as attributes. A stage process killed during a run leaves
its spool; the next one turns it into the run's trace (``finish_spools``), marked
``interrupted``, so a run whose points were kept keeps its trace too.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from server.common.store import trace_path

if TYPE_CHECKING:
    from server.stage_process.console import StageConsole

log = logging.getLogger(__name__)


def spool_path(data_dir: Path, run_id: int) -> Path:
    return data_dir / "traces" / f"run-{run_id}.spool"


class TraceCollector:
    """Rows of the recorder since the run began, pulled in pieces and spooled to disk."""

    def __init__(self, loop: StageConsole, spool: Path, attrs: dict[str, Any]) -> None:
        self._loop = loop
        self._after_s = loop.snapshot().t_s
        self._spool = spool
        self._attrs = {**attrs, "rate_hz": loop.rate_hz}
        self.columns: list[str] = []

    def pull(self) -> None:
        """The rows since the last pull, appended to the spool (the columns written first)."""
        names, rows = self._loop.recorder_window(self._after_s, None, None)
        rows = rows[rows[:, 0] > self._after_s] if len(rows) else rows
        if not len(rows):
            return
        if not self.columns:
            self.columns = names
            self._spool.parent.mkdir(parents=True, exist_ok=True)
            meta = {"columns": names, "attrs": self._attrs}
            _meta_path(self._spool).write_text(json.dumps(meta))
            self._spool.write_bytes(b"")
        with self._spool.open("ab") as f:
            f.write(np.ascontiguousarray(rows, dtype=np.float64).tobytes())
        self._after_s = float(rows[-1, 0])

    def save(self, path: Path, attrs: dict[str, Any]) -> None:
        """Write the spooled rows as HDF5 (group ``trace``, one dataset per column)."""
        self.pull()
        write_trace(self._spool, path, attrs)


def _meta_path(spool: Path) -> Path:
    return spool.with_suffix(".spool.json")


def write_trace(spool: Path, path: Path, attrs: dict[str, Any]) -> None:
    """The spool's rows as the HDF5 trace at ``path``; the spool removed once written."""
    import h5py

    meta_path = _meta_path(spool)
    if meta_path.is_file():
        meta = json.loads(meta_path.read_text())
        columns = list(meta["columns"])
        flat = np.fromfile(spool, dtype=np.float64) if spool.is_file() else np.empty(0)
        whole = len(flat) - len(flat) % len(columns)  # a row cut short by a kill is dropped
        rows = flat[:whole].reshape(-1, len(columns))
        attrs = {**meta["attrs"], **attrs}
    else:  # the run ended before its first pull
        columns, rows = [], np.empty((0, 0))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with h5py.File(tmp, "w") as f:
        group = f.create_group("trace")
        for i, name in enumerate(columns):
            group.create_dataset(name, data=rows[:, i], compression="gzip", compression_opts=1)
        for key, value in attrs.items():
            f.attrs[key] = value if isinstance(value, int | float | str) else json.dumps(value)
        f.attrs["saved_unix_s"] = time.time()
    tmp.replace(path)
    spool.unlink(missing_ok=True)
    meta_path.unlink(missing_ok=True)
    log.info("run trace of %d rows written to %s", len(rows), path)


def finish_spools(data_dir: Path) -> list[int]:
    """Turn the spools a killed stage process left into their runs' traces (``interrupted``);
    the runs they were for."""
    done = []
    for spool in sorted((data_dir / "traces").glob("run-*.spool")):
        run_id = int(spool.stem.removeprefix("run-"))
        try:
            write_trace(spool, trace_path(data_dir, run_id), {"status": "interrupted"})
        except (OSError, ValueError, KeyError) as exc:
            log.error("the spooled trace of run %d could not be written: %s", run_id, exc)
            continue
        done.append(run_id)
    return done
