"""A run's full servo-rate trace, kept as HDF5 beside the SQLite store (MATLAB and h5py read it).

The run pulls the recorder's rows after every point it visits, so a run longer than the
recorder's minute loses nothing; at its end the rows go to ``traces/run-<id>.h5`` with
one dataset per column (named with its unit) and the run's parameters as attributes.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sim.types import FloatArray

if TYPE_CHECKING:
    from server.loop_api import LoopApi

log = logging.getLogger(__name__)


def trace_path(data_dir: Path, run_id: int) -> Path:
    return data_dir / "traces" / f"run-{run_id}.h5"


class TraceCollector:
    """Rows of the recorder since the run began, pulled in pieces."""

    def __init__(self, loop: LoopApi) -> None:
        self._loop = loop
        self._after_s = loop.snapshot().t_s
        self._pieces: list[FloatArray] = []
        self.columns: list[str] = []

    def pull(self) -> None:
        names, rows = self._loop.recorder_window(self._after_s, None, None)
        rows = rows[rows[:, 0] > self._after_s] if len(rows) else rows
        if len(rows):
            self.columns = names
            self._pieces.append(rows)
            self._after_s = float(rows[-1, 0])

    def save(self, path: Path, attrs: dict[str, Any]) -> None:
        """Write the rows as HDF5 (group ``trace``, one dataset per column)."""
        import h5py

        self.pull()
        rows = np.concatenate(self._pieces) if self._pieces else np.empty((0, 0))
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        with h5py.File(tmp, "w") as f:
            group = f.create_group("trace")
            for i, name in enumerate(self.columns):
                group.create_dataset(name, data=rows[:, i], compression="gzip", compression_opts=1)
            for key, value in attrs.items():
                f.attrs[key] = value if isinstance(value, int | float | str) else json.dumps(value)
            f.attrs["rate_hz"] = self._loop.rate_hz
            f.attrs["saved_unix_s"] = time.time()
        tmp.replace(path)
        log.info("run trace of %d rows written to %s", len(rows), path)
