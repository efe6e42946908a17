"""What a scan saw, judged and written: tracking metrics per line, an HDF5 file and a CSV.

An executor (``scan_stream``, ``scan_wave``) hands back a ``Followed``: per sample of the
trajectory the probes' pose, the true pose (simulator only), the actuator targets and,
on a controller with a recorder, the pose of its recorded strain gauges. ``result``
judges the samples covered (a scan stopped early is judged as far as it got) with
``sim.scan.tracking_metrics``; ``write_files`` writes ``traces/scan-<id>.h5`` (group
``samples``, one dataset per column with its ``unit`` and ``name`` as attributes; groups
``segments``, ``lines``, the console's ``trace`` and the ``controller``'s record; the scan's
parameters as attributes) and ``traces/scan-<id>.csv`` (a row per sample).
"""

from __future__ import annotations

import csv
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from server.common.scan_plan import ScanPlan
from server.common.scan_specs import ScanIn
from sim.scan import Trajectory, tracking_metrics
from sim.types import FloatArray

if TYPE_CHECKING:
    from server.stage_process.console import StageConsole

log = logging.getLogger(__name__)
_POSE = (("x_um", "µm"), ("y_um", "µm"), ("gamma_urad", "µrad"))
_PZT = (("l1_um", "µm"), ("l2_um", "µm"), ("l3_um", "µm"))


@dataclass(frozen=True)
class ScanJob:
    """A scan while it runs: what it is, how it is followed, who holds the stage for it."""

    scan_id: int
    owner: str  # the stage's holder while it runs ("run:scan-<id>")
    body: ScanIn
    plan: ScanPlan
    trajectory: Trajectory  # the path: what the stage is judged against
    reference: FloatArray  # (n, 3) the positions streamed into the law (law space)
    cancel: threading.Event
    progress: Callable[[str, float], None]  # phase, its fraction done


class TickTrace:
    """The console's recorder rows since the scan began, pulled in pieces (the recorder
    keeps a minute; a scan may last longer)."""

    def __init__(self, console: StageConsole) -> None:
        self._console = console
        self._after_s = console.snapshot().t_s
        self._pieces: list[FloatArray] = []
        self.columns: list[str] = []

    def pull(self) -> None:
        names, rows = self._console.recorder_window(self._after_s, None, None)
        rows = rows[rows[:, 0] > self._after_s] if len(rows) else rows
        if len(rows):
            self.columns = names
            self._pieces.append(rows)
            self._after_s = float(rows[-1, 0])

    def rows(self) -> FloatArray:
        return np.concatenate(self._pieces) if self._pieces else np.empty((0, len(self.columns)))

    def column(self, name: str) -> FloatArray:
        return self.rows()[:, self.columns.index(name)]


@dataclass
class Followed:
    """What the stage did along the first ``samples`` samples of the trajectory."""

    status: str  # completed, cancelled, failed
    message: str | None
    samples: int
    measured: FloatArray  # (n, 3) the probes' pose; NaN where none was read
    targets: FloatArray  # (n, 3) the actuator targets, µm
    true: FloatArray | None = None  # (n, 3) the simulator's truth
    gauge: FloatArray | None = None  # (n, 3) the pose of the device's recorded gauges
    skipped: int = 0  # samples passed over after an overrun (filled in between)
    t0_s: float = math.nan  # the readings' clock at sample 0
    controller: dict[str, Any] = field(default_factory=dict)  # the device's record


def covered(trajectory: Trajectory, span: slice) -> Trajectory:
    """The samples ``span`` of the trajectory (its segments kept)."""
    return replace(
        trajectory,
        t_s=trajectory.t_s[span],
        position=trajectory.position[span],
        velocity=trajectory.velocity[span],
        acceleration=trajectory.acceleration[span],
        segment=trajectory.segment[span],
    )


def seen_span(values: FloatArray) -> slice:
    """From the first to the last row read (all finite)."""
    ok = np.nonzero(np.all(np.isfinite(values), axis=1))[0]
    return slice(int(ok[0]), int(ok[-1]) + 1) if len(ok) else slice(0, 0)


def fill_gaps(values: FloatArray) -> FloatArray | None:
    """Rows of NaN between rows read interpolated linearly from their neighbours, per
    column (never extrapolated); None when nothing was read at all."""
    out = np.array(values, dtype=np.float64)
    ok = np.all(np.isfinite(out), axis=1)
    if not ok.any():
        return None
    if ok.all():
        return out
    k = np.arange(len(out))
    for j in range(out.shape[1]):
        out[:, j] = np.interp(k, k[ok], out[ok, j], left=math.nan, right=math.nan)
    return out


def result(trajectory: Trajectory, f: Followed) -> dict[str, Any]:
    """``summary`` and ``lines`` (``TrackingMetrics.to_dict``) of the samples covered, the
    gauge pose's figures beside them where the device recorded one."""
    out: dict[str, Any] = {"samples": f.samples, "skipped": f.skipped, "summary": None,
                           "lines": []}  # fmt: skip
    n = f.samples
    measured, gauge = f.measured[:n], None if f.gauge is None else f.gauge[:n]
    if not np.isfinite(measured).any() and gauge is not None:  # no probes: the device's
        measured, gauge = gauge, None  # own sensors are the measurement
    span = seen_span(measured if gauge is None else np.hstack([measured, gauge]))
    traj = covered(trajectory, span)
    m = fill_gaps(measured[span])
    true = None if f.true is None else fill_gaps(f.true[:n][span])
    g = None if gauge is None else fill_gaps(gauge[span])
    if m is None or not traj.data_mask().any():
        return out
    out["judged"] = [span.start, span.stop]
    out.update(tracking_metrics(traj, m, true).to_dict())
    if g is not None:
        by_gauge = tracking_metrics(traj, g).to_dict()
        for line, gl in zip(out["lines"], by_gauge["lines"], strict=True):
            line["rms_gauge_um"] = gl["rms_measured_um"]
            line["peak_gauge_um"] = gl["peak_measured_um"]
        out["summary"]["rms_gauge_um"] = by_gauge["summary"]["rms_measured_um"]
        out["summary"]["peak_gauge_um"] = by_gauge["summary"]["peak_measured_um"]
    return out


def _columns(trajectory: Trajectory, f: Followed) -> list[tuple[str, str, FloatArray]]:
    """(name, unit, values) of every per-sample column, the samples covered."""
    n = f.samples
    seg = trajectory.segment[:n]
    cols: list[tuple[str, str, FloatArray]] = [
        ("t_s", "s", trajectory.t_s[:n]),
        ("segment_int", "", seg.astype(np.float64)),
        ("line_int", "", np.array([trajectory.segments[s].line for s in seg], dtype=np.float64)),
        ("data_bool", "", trajectory.data_mask()[:n].astype(np.float64)),
    ]
    blocks = [("commanded", _POSE, trajectory.position), ("measured", _POSE, f.measured),
              ("true", _POSE, f.true), ("gauge", _POSE, f.gauge),
              ("target", _PZT, f.targets)]  # fmt: skip
    for prefix, names, values in blocks:
        if values is None:
            continue
        for i, (name, unit) in enumerate(names):
            cols.append((f"{prefix}_{name}", unit, values[:n, i]))
    return cols


def write_files(
    paths: tuple[Path, Path],
    trajectory: Trajectory,
    f: Followed,
    attrs: dict[str, Any],
    trace: TickTrace | None,
) -> None:
    """The scan's HDF5 and CSV files (module docstring); each written then renamed."""
    h5_path, csv_path = paths
    h5_path.parent.mkdir(parents=True, exist_ok=True)
    cols = _columns(trajectory, f)
    _write_h5(h5_path, trajectory, f, cols, attrs, trace)
    tmp = csv_path.with_suffix(".tmp")
    with tmp.open("w", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(["scan_id", *(name for name, _, _ in cols)])
        table = np.column_stack([v for _, _, v in cols]) if cols else np.empty((0, 0))
        sid = attrs.get("scan_id", "")
        for row in table.tolist():
            writer.writerow([sid, *(_cell(v) for v in row)])
    tmp.replace(csv_path)
    log.info("scan %s: %d samples written to %s and %s", attrs.get("scan_id"), f.samples,
             h5_path, csv_path)  # fmt: skip


def _cell(v: float) -> str:
    return (
        ""
        if not math.isfinite(v)
        else repr(int(v))
        if v.is_integer() and abs(v) < 1e15
        else repr(v)
    )


def _write_h5(
    path: Path,
    trajectory: Trajectory,
    f: Followed,
    cols: list[tuple[str, str, FloatArray]],
    attrs: dict[str, Any],
    trace: TickTrace | None,
) -> None:
    import h5py

    tmp = path.with_suffix(".h5tmp")
    with h5py.File(tmp, "w") as h5:
        samples = h5.create_group("samples")
        for name, unit, values in cols:
            ds = samples.create_dataset(name, data=values, compression="gzip", compression_opts=1)
            ds.attrs["unit"], ds.attrs["name"] = unit, name
        segs = h5.create_group("segments")
        for key in ("kind", "line", "direction", "data", "t_start_s", "t_stop_s"):
            col = [getattr(s, key) for s in trajectory.segments]
            segs.create_dataset(key, data=[("" if v is None else v) for v in col])
        if f.controller:
            ctl = h5.create_group("controller")
            for name, values in f.controller.get("columns", {}).items():
                ctl.create_dataset(name, data=np.asarray(values))
            for key, value in f.controller.items():
                if key != "columns":
                    ctl.attrs[key] = (
                        value if isinstance(value, int | float | str) else json.dumps(value)
                    )
        if trace is not None:
            _trace_group(h5, trace)
        for key, value in attrs.items():
            h5.attrs[key] = value if isinstance(value, int | float | str) else json.dumps(value)
        h5.attrs["saved_unix_s"] = time.time()
    tmp.replace(path)


def _trace_group(h5: Any, trace: TickTrace) -> None:
    """The console's own ticks over the scan (the recorder's columns, named with units)."""
    trace.pull()
    rows = trace.rows()
    group = h5.create_group("trace")
    for i, name in enumerate(trace.columns):
        group.create_dataset(name, data=rows[:, i], compression="gzip", compression_opts=1)
