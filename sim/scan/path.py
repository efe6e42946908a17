"""A scan path in the stage's coordinates, and the path sampled at a rate.

``build_path(spec)`` gives a ``Path``: its duration, its segments and ``evaluate(t)``,
the pose (x µm, y µm, γ µrad) with its velocity and acceleration at any times, exact
(the patterns are closed forms: ``sim.scan.lines``, ``sim.scan.curves``). The scan
frame (u, w) maps to the stage by the rotation and the centre,
x = cₓ + u cos φ − w sin φ, y = c_y + u sin φ + w cos φ, which keeps C2 continuity.

``sample(path, rate_hz)`` evaluates it at t_k = k / rate (the loop or servo rate that
will stream it) into a ``Trajectory``: arrays, a segment index per sample and the
segment table, which is what verification, the control loop and the metrics read.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from sim.scan import lines
from sim.scan.curves import LissajousPath, SpiralPath
from sim.scan.pieces import Piece, Segment
from sim.scan.spec import Pattern, ScanSpec
from sim.types import FloatArray

Frame3 = tuple[FloatArray, FloatArray, FloatArray]
MAX_SAMPLES = 20_000_000  # 20 M samples: 3.5 h at 1 kHz, 1.3 GB of arrays


class Path(Protocol):
    """A continuous path: ``evaluate`` is exact at any time in [0, duration_s]."""

    spec: ScanSpec
    duration_s: float
    segments: tuple[Segment, ...]

    def evaluate(self, t_s: FloatArray) -> Frame3: ...


def _rotate(spec: ScanSpec, frame: Frame3) -> Frame3:
    """Scan frame (u, w, γ) to the stage (x, y, γ): rotation by φ, then the centre."""
    phi = math.radians(spec.rotation_deg)
    c, s = math.cos(phi), math.sin(phi)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    pos, vel, acc = (np.asarray(a @ rot.T, dtype=np.float64) for a in frame)
    pos[:, 0] += spec.center_um[0]
    pos[:, 1] += spec.center_um[1]
    return pos, vel, acc


class PiecewisePath:
    """A path of polynomial pieces (raster, snake, points)."""

    def __init__(self, spec: ScanSpec, pieces: list[Piece], segments: list[Segment]) -> None:
        self.spec = spec
        self.segments = tuple(segments)
        self._starts = np.array([s.t_start_s for s in segments])
        self._coeffs = np.stack([p.coeffs for p in pieces])  # (n_pieces, 3, 6)
        self.duration_s = float(segments[-1].t_stop_s)

    def evaluate_frame(self, t_s: FloatArray) -> Frame3:
        """u, w, γ with their derivatives, each (n, 3), at t_s clipped to the path."""
        t = np.clip(np.asarray(t_s, dtype=np.float64), 0.0, self.duration_s)
        idx = np.clip(np.searchsorted(self._starts, t, side="right") - 1, 0, len(self._starts) - 1)
        local = t - self._starts[idx]
        c = self._coeffs[idx]  # (n, 3, 6)
        n = np.arange(6)
        pw = local[:, None] ** n
        low = np.zeros_like(pw)
        low[:, 1:] = pw[:, :-1] * n[1:]
        low2 = np.zeros_like(pw)
        low2[:, 2:] = pw[:, :-2] * (n[2:] * (n[2:] - 1))
        return (
            np.einsum("nak,nk->na", c, pw),
            np.einsum("nak,nk->na", c, low),
            np.einsum("nak,nk->na", c, low2),
        )

    def evaluate(self, t_s: FloatArray) -> Frame3:
        return _rotate(self.spec, self.evaluate_frame(t_s))


class CurvePath:
    """A path in closed form (spiral, Lissajous) in the stage's coordinates."""

    def __init__(self, spec: ScanSpec, curve: SpiralPath | LissajousPath) -> None:
        self.spec = spec
        self._curve = curve
        self.segments = curve.segments
        self.duration_s = curve.duration_s

    def evaluate(self, t_s: FloatArray) -> Frame3:
        t = np.clip(np.asarray(t_s, dtype=np.float64), 0.0, self.duration_s)
        return _rotate(self.spec, self._curve.evaluate_frame(t))


def _pieces(fn: Callable[[ScanSpec], tuple[list[Piece], list[Segment]]]) -> Callable[..., Path]:
    def build(spec: ScanSpec) -> Path:
        return PiecewisePath(spec, *fn(spec))

    return build


_BUILDERS: dict[Pattern, Callable[[ScanSpec], Path]] = {
    "raster": _pieces(lines.raster),
    "snake": _pieces(lines.snake),
    "points": _pieces(lines.points),
    "spiral": lambda spec: CurvePath(spec, SpiralPath(spec)),
    "lissajous": lambda spec: CurvePath(spec, LissajousPath(spec)),
}


def build_path(spec: ScanSpec) -> Path:
    """The continuous path of ``spec``."""
    return _BUILDERS[spec.pattern](spec)


def slowed(spec: ScanSpec, factor: float) -> ScanSpec:
    """``spec`` run ``factor`` times slower: every velocity / factor, acceleration / factor²."""
    if not (math.isfinite(factor) and factor > 0):
        raise ValueError(f"factor must be finite and > 0, got {factor!r}")
    pts = tuple(
        p._replace(dwell_s=None if p.dwell_s is None else p.dwell_s * factor) for p in spec.points
    )
    if spec.line_rate_hz is not None:
        return replace(spec, line_rate_hz=spec.line_rate_hz / factor, points=pts)
    assert spec.pixel_time_s is not None
    return replace(spec, pixel_time_s=spec.pixel_time_s * factor, points=pts)


@dataclass(frozen=True)
class Trajectory:
    """A path sampled at ``rate_hz``: per sample the pose (x µm, y µm, γ µrad), its
    velocity (per s) and acceleration (per s²), and the index of its segment."""

    spec: ScanSpec
    rate_hz: float
    t_s: FloatArray  # (n,)
    position: FloatArray  # (n, 3)
    velocity: FloatArray  # (n, 3)
    acceleration: FloatArray  # (n, 3)
    segment: NDArray[np.intp]  # (n,) index into segments
    segments: tuple[Segment, ...]

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def duration_s(self) -> float:
        return float(self.segments[-1].t_stop_s)

    def sample_range(self, index: int) -> tuple[int, int]:
        """[start, stop) of the samples of segment ``index``."""
        lo, hi = np.searchsorted(self.segment, [index, index + 1])
        return int(lo), int(hi)

    def data_mask(self) -> NDArray[np.bool_]:
        """True at the samples of data segments (lines and dwells a detector records)."""
        flags = np.array([s.data for s in self.segments])
        return np.asarray(flags[self.segment], dtype=np.bool_)

    def segment_table(self) -> list[dict[str, Any]]:
        """One row per segment: its labels, times and [start, stop) samples."""
        rows = []
        for k, s in enumerate(self.segments):
            lo, hi = self.sample_range(k)
            rows.append({**s.to_dict(), "start": lo, "stop": hi})
        return rows

    def frames(self) -> dict[str, Any]:
        """The data lines' pixels in scanspec's terms: per frame its midpoint, lower and
        upper bounds (x, y, γ at the pixel's middle, start and end times), ``gap`` (the
        frame does not continue the one before) and ``duration`` (s). Points: one
        frame per dwell, bounds equal to its midpoint."""
        path = build_path(self.spec)
        t_lo: list[float] = []
        t_hi: list[float] = []
        gap: list[bool] = []
        for s in self.segments:
            if not s.data:
                continue
            n = 1 if s.kind == "dwell" else self.spec.points_per_line
            edges = np.linspace(s.t_start_s, s.t_stop_s, n + 1)
            t_lo += edges[:-1].tolist()
            t_hi += edges[1:].tolist()
            gap += [True] + [False] * (n - 1)
        lo, hi = np.array(t_lo), np.array(t_hi)
        mid = path.evaluate(0.5 * (lo + hi))[0]
        lower, upper = path.evaluate(lo)[0], path.evaluate(hi)[0]
        if self.spec.pattern == "points":
            lower = upper = mid
        names = ("x_um", "y_um", "gamma_urad")
        return {
            "midpoints": {n: mid[:, i].tolist() for i, n in enumerate(names)},
            "lower": {n: lower[:, i].tolist() for i, n in enumerate(names)},
            "upper": {n: upper[:, i].tolist() for i, n in enumerate(names)},
            "gap": gap,
            "duration": (hi - lo).tolist(),
        }


def sample(path: Path, rate_hz: float) -> Trajectory:
    """The path at t_k = k / rate_hz, k = 0 … ⌈duration · rate⌉ (the last at rest at the end)."""
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be finite and > 0, got {rate_hz!r}")
    n = math.ceil(path.duration_s * rate_hz - 1e-9) + 1
    if n > MAX_SAMPLES:
        raise ValueError(
            f"the path needs {n} samples at {rate_hz:g} Hz, more than {MAX_SAMPLES}: "
            "fewer lines, a faster line rate or a lower rate"
        )
    t = np.arange(n) / rate_hz
    pos, vel, acc = path.evaluate(t)
    starts = np.array([s.t_start_s for s in path.segments])
    seg = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
    return Trajectory(
        path.spec, float(rate_hz), t, pos, vel, acc, seg.astype(np.intp), path.segments
    )
