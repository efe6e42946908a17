"""Tracking error of a scan, per line and direction, from what was commanded and seen.

At every sample k the tracking error is e_k = pose_k − commanded_k, on the probes'
measured pose and, on a simulator, on the true pose. Only data samples count (lines and
dwells; turnarounds, flybacks, run-up and run-out are excluded). Per line and direction:

- in-plane: rms = √(mean(e_x² + e_y²)) and peak = max √(e_x² + e_y²) (µm), and the
  same per axis (RMS of e_x and of e_y);
- rotation: rms and peak of |e_γ| (µrad).

The true figures are None where the truth is unknown (hardware). The summary gathers
all data samples, the line with the largest true (else measured) RMS, and the counts.
``to_dict`` gives ``summary`` and ``lines``, the keys the REST API serves as they are.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.scan.path import Trajectory
from sim.types import FloatArray


@dataclass(frozen=True)
class ErrorFigures:
    """RMS and peak of one error series (samples × 3: x µm, y µm, γ µrad)."""

    rms_um: float
    peak_um: float
    rms_x_um: float
    rms_y_um: float
    rms_gamma_urad: float
    peak_gamma_urad: float

    @classmethod
    def of(cls, err: FloatArray) -> ErrorFigures:
        planar = np.hypot(err[:, 0], err[:, 1])
        return cls(
            float(np.sqrt(np.mean(planar**2))),
            float(np.max(planar)),
            float(np.sqrt(np.mean(err[:, 0] ** 2))),
            float(np.sqrt(np.mean(err[:, 1] ** 2))),
            float(np.sqrt(np.mean(err[:, 2] ** 2))),
            float(np.max(np.abs(err[:, 2]))),
        )

    def keyed(self, which: str) -> dict[str, float]:
        """Keys as ``rms_true_um``, ``peak_true_um``, ``rms_true_x_um`` …"""
        return {
            f"rms_{which}_um": self.rms_um,
            f"peak_{which}_um": self.peak_um,
            f"rms_{which}_x_um": self.rms_x_um,
            f"rms_{which}_y_um": self.rms_y_um,
            f"rms_{which}_gamma_urad": self.rms_gamma_urad,
            f"peak_{which}_gamma_urad": self.peak_gamma_urad,
        }


_NO_TRUTH = dict.fromkeys(ErrorFigures(0, 0, 0, 0, 0, 0).keyed("true"))


@dataclass(frozen=True)
class LineMetrics:
    """One line in one direction (a table point: its dwell, direction None)."""

    line: int
    direction: str | None
    samples: int
    t_start_s: float
    t_stop_s: float
    measured: ErrorFigures
    true: ErrorFigures | None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "line": self.line,
            "direction": self.direction,
            "samples": self.samples,
            "t_start_s": self.t_start_s,
            "t_stop_s": self.t_stop_s,
        }
        out.update(self.true.keyed("true") if self.true is not None else _NO_TRUTH)
        out.update(self.measured.keyed("measured"))
        return out


@dataclass(frozen=True)
class TrackingMetrics:
    """Per line and direction, and over all data samples (module docstring)."""

    lines: tuple[LineMetrics, ...]
    measured: ErrorFigures
    true: ErrorFigures | None
    samples: int
    worst: LineMetrics

    def to_dict(self) -> dict[str, Any]:
        summary: dict[str, Any] = {"lines": len(self.lines), "samples": self.samples}
        summary.update(self.true.keyed("true") if self.true is not None else _NO_TRUTH)
        summary.update(self.measured.keyed("measured"))
        w = self.worst
        summary["worst_line"] = {"line": w.line, "direction": w.direction}
        summary["max_line_rms_true_um"] = None if w.true is None else w.true.rms_um
        summary["max_line_rms_measured_um"] = max(m.measured.rms_um for m in self.lines)
        return {"summary": summary, "lines": [m.to_dict() for m in self.lines]}


def _as_samples(name: str, a: FloatArray | None, n: int) -> FloatArray | None:
    if a is None:
        return None
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != (n, 3):
        raise ValueError(f"{name} must have shape ({n}, 3) like the trajectory, got {arr.shape}")
    return arr


def _per_line(
    trajectory: Trajectory, cmd: FloatArray, meas: FloatArray, tru: FloatArray | None
) -> list[LineMetrics]:
    """The data segments grouped by (line, direction), in time order."""
    groups: dict[tuple[int, str | None], list[int]] = {}
    for k, s in enumerate(trajectory.segments):
        if s.data:
            groups.setdefault((s.line, s.direction), []).append(k)
    out = []
    for (line, direction), segs in sorted(groups.items(), key=lambda kv: kv[1][0]):
        sel = np.isin(trajectory.segment, segs)
        if not sel.any():
            continue  # a segment shorter than a sample period
        idx = np.nonzero(sel)[0]
        out.append(LineMetrics(
            line, direction, int(idx.shape[0]),
            float(trajectory.t_s[idx[0]]), float(trajectory.t_s[idx[-1]]),
            ErrorFigures.of(meas[sel] - cmd[sel]),
            None if tru is None else ErrorFigures.of(tru[sel] - cmd[sel]),
        ))  # fmt: skip
    return out


def tracking_metrics(
    trajectory: Trajectory,
    measured: FloatArray,
    true: FloatArray | None = None,
    commanded: FloatArray | None = None,
) -> TrackingMetrics:
    """Metrics of poses (n, 3) seen at the trajectory's samples; ``commanded`` defaults to
    the trajectory's positions, ``true`` is None on hardware."""
    n = len(trajectory)
    cmd = _as_samples("commanded", commanded, n)
    cmd = trajectory.position if cmd is None else cmd
    meas = _as_samples("measured", measured, n)
    assert meas is not None
    tru = _as_samples("true", true, n)
    mask = trajectory.data_mask()
    if not mask.any():
        raise ValueError("the trajectory has no data samples to judge")
    lines = _per_line(trajectory, cmd, meas, tru)
    worst = max(lines, key=lambda m: (m.true or m.measured).rms_um)
    return TrackingMetrics(
        tuple(lines),
        ErrorFigures.of(meas[mask] - cmd[mask]),
        None if tru is None else ErrorFigures.of(tru[mask] - cmd[mask]),
        int(mask.sum()),
        worst,
    )
