"""Building blocks of a scan path: C2 polynomial pieces in the scan frame, and segments.

A piece is one interval of time over which each scan-frame axis (u along the lines, w
across them, γ) is a polynomial of degree ≤ 5 in the local time t (s). Three kinds
cover the line patterns, each meeting its neighbours in position, velocity and
acceleration (C2) at both ends:

- constant velocity, p = p₀ + V t (a line);
- a velocity change V₁ → V₂ over T whose acceleration is a parabolic pulse,
  v = V₁ + (V₂ − V₁)(3τ² − 2τ³), τ = t/T: a = 0 at both ends, peak 1.5 |V₂ − V₁|/T,
  distance (V₁ + V₂) T/2 (turnarounds, run-up, run-out);
- a rest-to-rest minimum-jerk step of D over T, p = p₀ + D(10τ³ − 15τ⁴ + 6τ⁵): v and a
  zero at both ends, peaks 1.875 D/T and 5.774 D/T² (flyback, the step between lines,
  moves between table points).

A segment labels a stretch of the path for the segment table and the metrics: its kind,
the line it belongs to, the direction along the line and whether it is data.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from sim.types import FloatArray

SegmentKind = Literal["run_up", "line", "turnaround", "flyback", "run_out", "move", "dwell"]
Direction = Literal["forward", "backward"]
_DEG = 6  # coefficients per axis: degree 5


@dataclass(frozen=True)
class Segment:
    """A labelled stretch [t_start_s, t_stop_s) of a path.

    ``line`` is the line (or table point) it belongs to, −1 for none (the run-up before the
    first line); ``data`` marks the samples a detector records (turnarounds never are).
    """

    kind: SegmentKind
    line: int
    direction: Direction | None
    data: bool
    t_start_s: float
    t_stop_s: float

    def to_dict(self) -> dict[str, object]:
        return {
            "kind": self.kind,
            "line": self.line,
            "direction": self.direction,
            "data": self.data,
            "t_start_s": self.t_start_s,
            "t_stop_s": self.t_stop_s,
        }


@dataclass(frozen=True)
class Piece:
    """Polynomials p(t) = Σ c[axis, n] tⁿ of the local time t ∈ [0, duration_s], one row
    per scan-frame axis (u µm, w µm, γ µrad)."""

    duration_s: float
    coeffs: FloatArray  # (3, 6)

    def end_state(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position, velocity and acceleration of each axis at the end of the piece."""
        p, v, a = evaluate_piece(self.coeffs, np.array([self.duration_s]))
        return p[0], v[0], a[0]


def evaluate_piece(
    coeffs: FloatArray, t_s: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Position, velocity, acceleration, each (n, 3), of a piece at local times t_s (n,)."""
    n = np.arange(_DEG)
    powers = t_s[:, None] ** n  # (n, 6)
    lower = np.zeros_like(powers)
    lower[:, 1:] = powers[:, :-1]  # t^(n−1)
    lower2 = np.zeros_like(powers)
    lower2[:, 2:] = powers[:, :-2]  # t^(n−2)
    pos = powers @ coeffs.T
    vel = (lower * n) @ coeffs.T
    acc = (lower2 * (n * (n - 1))) @ coeffs.T
    return pos, vel, acc


def _scaled(tau_coeffs: FloatArray, duration_s: float) -> FloatArray:
    """Coefficients in τ = t/T to coefficients in t."""
    return tau_coeffs / duration_s ** np.arange(_DEG)


def hold(p0_um: float) -> FloatArray:
    """One axis standing at p0."""
    c = np.zeros(_DEG)
    c[0] = p0_um
    return c


def cruise(p0_um: float, v_um_s: float) -> FloatArray:
    """One axis at constant velocity from p0 (a line)."""
    c = hold(p0_um)
    c[1] = v_um_s
    return c


def blend(p0_um: float, v1_um_s: float, v2_um_s: float, duration_s: float) -> FloatArray:
    """Velocity change V₁ → V₂ with a parabolic acceleration pulse (module docstring):
    p = p₀ + V₁ t + (V₂ − V₁) T (τ³ − τ⁴/2)."""
    dv = (v2_um_s - v1_um_s) * duration_s
    tau = np.array([p0_um, v1_um_s * duration_s, 0.0, dv, -0.5 * dv, 0.0])
    return _scaled(tau, duration_s)


def step(p0_um: float, p1_um: float, duration_s: float) -> FloatArray:
    """Rest-to-rest minimum-jerk step p₀ → p₁ (module docstring): D(10τ³ − 15τ⁴ + 6τ⁵)."""
    d = p1_um - p0_um
    tau = np.array([p0_um, 0.0, 0.0, 10.0 * d, -15.0 * d, 6.0 * d])
    return _scaled(tau, duration_s)


def blend_distance_um(v1_um_s: float, v2_um_s: float, duration_s: float) -> float:
    """Distance covered by ``blend``: the mean of the two velocities times T."""
    return 0.5 * (v1_um_s + v2_um_s) * duration_s


def reversal_excursion_um(v_um_s: float, duration_s: float) -> float:
    """How far past its start a ``blend`` from V to −V reaches (at τ = ½): 5/16 V T."""
    return 0.3125 * v_um_s * duration_s


class PieceList:
    """Pieces appended in time order with their segment labels; each piece continues from
    the end state of the one before (the builders check this, tests hold it)."""

    def __init__(self) -> None:
        self.pieces: list[Piece] = []
        self.segments: list[Segment] = []
        self.t_s = 0.0

    def add(
        self,
        axes: tuple[FloatArray, FloatArray, FloatArray],
        duration_s: float,
        kind: SegmentKind,
        line: int,
        direction: Direction | None = None,
        data: bool = False,
    ) -> None:
        if not duration_s > 0:
            raise ValueError(f"a {kind} segment needs a duration > 0, got {duration_s!r} s")
        self.pieces.append(Piece(duration_s, np.vstack(axes)))
        self.segments.append(Segment(kind, line, direction, data, self.t_s, self.t_s + duration_s))
        self.t_s += duration_s

    def end(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position, velocity and acceleration per axis where the last piece ends."""
        return self.pieces[-1].end_state()
