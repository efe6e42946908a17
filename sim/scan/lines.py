"""The line patterns (raster, snake) and the table of points as C2 polynomial pieces.

In the scan frame, lines run along u from −W/2 to +W/2 at constant speed V = W / T_d and
are stepped along w, from −H/2 to +H/2 in N − 1 equal steps. With the period of a line
P = 1/R (or, from the pixel time τ, the data time T_d = M τ), each pattern spends the
share ``data_fraction`` f of it on data:

- **raster** (flyback): T_d = f P. The rest is the turnaround after the line (V → 0 in
  (1 − f) P / 4), the flyback (a minimum-jerk step back past the line's start, (1 − f) P / 2,
  w stepping to the next line meanwhile) and the run-up (0 → V in (1 − f) P / 4).
- **raster with backward data** (trace and retrace at the same speed): T_d = f P / 2 each
  way; a reversal V → −V at the far end and −V → V at the near end, (1 − f) P / 2 each, w
  stepping during the latter.
- **snake**: every pass is a line, alternately forward and backward: T_d = f P and a
  reversal of (1 − f) P with the step of w.
- **points**: the table's points in order, each a dwell of f P (or its own dwell), joined
  by rest-to-rest minimum-jerk moves of (1 − f) P in u, w and γ at once.

Every piece starts from the state the previous one ended in (position, velocity and
acceleration), so the path is C2; it starts and ends at rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.scan import pieces as pc
from sim.scan.pieces import Direction, Piece, PieceList, Segment
from sim.scan.spec import ScanSpec
from sim.types import FloatArray


@dataclass(frozen=True)
class LineTiming:
    """A line pattern's times (s) and speed (µm/s), from its spec."""

    period_s: float
    data_s: float
    turn_s: float  # each reversal (or raster turnaround)
    flyback_s: float  # raster only; 0 elsewhere
    speed_um_s: float


def line_timing(spec: ScanSpec) -> LineTiming:
    """The times of ``spec``'s lines (module docstring)."""
    f, width = spec.data_fraction, spec.size_um[0]
    retrace = spec.pattern == "raster" and spec.backward
    passes = 2 if retrace else 1  # data passes in one line period
    if spec.line_rate_hz is not None:
        period = 1.0 / spec.line_rate_hz
        data = f * period / passes
    else:
        assert spec.pixel_time_s is not None
        data = spec.points_per_line * spec.pixel_time_s
        period = passes * data / f
    rest = (1.0 - f) * period
    if spec.pattern == "raster" and not retrace:
        return LineTiming(period, data, rest / 4, rest / 2, width / data)
    return LineTiming(period, data, rest / passes, 0.0, width / data)


def _w_positions(spec: ScanSpec) -> FloatArray:
    h, n = spec.size_um[1], spec.lines
    return np.zeros(1) if n == 1 else np.linspace(-h / 2, h / 2, n)


class _Builder:
    """Appends pieces to a ``PieceList`` from the present end state of u and w."""

    def __init__(self, spec: ScanSpec, u0_um: float, w0_um: float) -> None:
        self.spec = spec
        self.out = PieceList()
        self.u, self.w = u0_um, w0_um

    def _gamma(self, w_axis: FloatArray) -> FloatArray:
        """γ's polynomial: held, or the affine image of w's across the height."""
        s = self.spec
        h = s.size_um[1]
        g = w_axis * (s.gamma_span_urad / h if h > 0 else 0.0)
        g[0] += s.gamma_urad
        return g

    def add(
        self,
        u_axis: FloatArray,
        w_axis: FloatArray,
        duration_s: float,
        kind: pc.SegmentKind,
        line: int,
        direction: Direction | None = None,
        data: bool = False,
    ) -> None:
        self.out.add((u_axis, w_axis, self._gamma(w_axis)), duration_s, kind, line, direction, data)
        p, _, _ = self.out.end()
        self.u, self.w = float(p[0]), float(p[1])

    def cruise(self, v: float, t: float, line: int, direction: Direction) -> None:
        s = self.spec
        data = s.forward_data if direction == "forward" else s.backward
        self.add(pc.cruise(self.u, v), pc.hold(self.w), t, "line", line, direction, data)

    def blend(
        self,
        v1: float,
        v2: float,
        t: float,
        kind: pc.SegmentKind,
        line: int,
        w_to: float | None = None,
    ) -> None:
        w_axis = pc.hold(self.w) if w_to is None else pc.step(self.w, w_to, t)
        self.add(pc.blend(self.u, v1, v2, t), w_axis, t, kind, line)


def raster(spec: ScanSpec) -> tuple[list[Piece], list[Segment]]:
    """A raster with flyback, or with trace and retrace (``backward_data``)."""
    tm, ws = line_timing(spec), _w_positions(spec)
    half, v = spec.size_um[0] / 2, tm.speed_um_s
    if spec.backward:
        return _retrace(spec, tm, ws)
    run_up = tm.turn_s
    b = _Builder(spec, -half - pc.blend_distance_um(0.0, v, run_up), float(ws[0]))
    b.blend(0.0, v, run_up, "run_up", 0)
    for k, w in enumerate(ws):
        b.cruise(v, tm.data_s, k, "forward")
        if k == len(ws) - 1:
            b.blend(v, 0.0, tm.turn_s, "run_out", k)
            break
        b.blend(v, 0.0, tm.turn_s, "turnaround", k)
        start = -half - pc.blend_distance_um(0.0, v, run_up)
        b.add(
            pc.step(b.u, start, tm.flyback_s),
            pc.step(float(w), float(ws[k + 1]), tm.flyback_s),
            tm.flyback_s,
            "flyback",
            k,
        )
        b.blend(0.0, v, run_up, "run_up", k + 1)
    return b.out.pieces, b.out.segments


def _retrace(spec: ScanSpec, tm: LineTiming, ws: FloatArray) -> tuple[list[Piece], list[Segment]]:
    half, v, ends = spec.size_um[0] / 2, tm.speed_um_s, tm.turn_s / 2
    b = _Builder(spec, -half - pc.blend_distance_um(0.0, v, ends), float(ws[0]))
    b.blend(0.0, v, ends, "run_up", 0)
    for k in range(len(ws)):
        b.cruise(v, tm.data_s, k, "forward")
        b.blend(v, -v, tm.turn_s, "turnaround", k)
        b.cruise(-v, tm.data_s, k, "backward")
        if k == len(ws) - 1:
            b.blend(-v, 0.0, ends, "run_out", k)
        else:
            b.blend(-v, v, tm.turn_s, "turnaround", k, w_to=float(ws[k + 1]))
    return b.out.pieces, b.out.segments


def snake(spec: ScanSpec) -> tuple[list[Piece], list[Segment]]:
    """Alternate passes, each a line; the step across during each reversal."""
    tm, ws = line_timing(spec), _w_positions(spec)
    half, v, ends = spec.size_um[0] / 2, tm.speed_um_s, tm.turn_s / 2
    b = _Builder(spec, -half - pc.blend_distance_um(0.0, v, ends), float(ws[0]))
    b.blend(0.0, v, ends, "run_up", 0)
    for k in range(len(ws)):
        vk = v if k % 2 == 0 else -v
        b.cruise(vk, tm.data_s, k, "forward" if k % 2 == 0 else "backward")
        if k == len(ws) - 1:
            b.blend(vk, 0.0, ends, "run_out", k)
        else:
            b.blend(vk, -vk, tm.turn_s, "turnaround", k, w_to=float(ws[k + 1]))
    return b.out.pieces, b.out.segments


def points(spec: ScanSpec) -> tuple[list[Piece], list[Segment]]:
    """The table's points in order: dwell (data), then a minimum-jerk move to the next."""
    f = spec.data_fraction
    if spec.line_rate_hz is not None:
        dwell = f / spec.line_rate_hz
    else:
        assert spec.pixel_time_s is not None
        dwell = spec.pixel_time_s
    move = dwell * (1.0 - f) / f
    out = PieceList()
    pts = spec.points
    gammas = [spec.gamma_urad if p.gamma_urad is None else p.gamma_urad for p in pts]
    for k, p in enumerate(pts):
        axes = (pc.hold(p.u_um), pc.hold(p.w_um), pc.hold(gammas[k]))
        out.add(axes, dwell if p.dwell_s is None else p.dwell_s, "dwell", k, None, True)
        if k + 1 < len(pts):
            q = pts[k + 1]
            steps = (
                pc.step(p.u_um, q.u_um, move),
                pc.step(p.w_um, q.w_um, move),
                pc.step(gammas[k], gammas[k + 1], move),
            )
            out.add(steps, move, "move", k + 1)
    return out.pieces, out.segments
