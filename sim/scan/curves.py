"""The curved patterns, spiral and Lissajous, in closed form with their derivatives.

**Spiral** (Archimedean, constant angular velocity): in the scan frame
u = (W/2) ρ cos θ, w = (H/2) ρ sin θ with ρ = θ/θ_end, so the path ends on the frame's
ellipse. θ̇ rises from 0 to Ω = 2π R (R rings per second, or 1/(M τ) for M pixels of τ
per ring) with a parabolic pulse of angular acceleration over T_r = (1 − f)/R, turns N
rings (the lines) at Ω, and falls back to 0 over T_r. At θ = 0 the radius is 0, and with
θ̇ = θ̈ = 0 there the path starts at rest at the centre; it stops at rest on the rim.
Chain rule, with c = cos θ, s = sin θ:
d(ρc)/dt = θ̇(c − θ s)/θ_end, d²(ρc)/dt² = [θ̈(c − θ s) − θ̇²(2 s + θ c)]/θ_end,
and d(ρs)/dt, d²(ρs)/dt² likewise with (s + θ c) and (2 c − θ s).

**Lissajous**: u = −(W/2) E(t) cos(ω_u t'), w = (H/2) E(t) sin(ω_w t'), t' = t − T_e,
with f_u = R/2 (each half-cycle of u is a line), f_w = f_u (n − 1)/n for n = N/2 cycles
of u (coprime frequencies: the figure closes after n/f_u and covers the frame), and an
envelope E rising 0 → 1 over T_e = 4/R (two cycles of u) by the minimum-jerk polynomial
(E, Ė, Ë zero at the start: the path starts at rest at the centre) and falling back at
the end; so long a ramp keeps the figure's spectrum near f_u. Each
half-cycle's central share f is its data line, the rest turnaround. p = A E g gives
v = A(Ė g + E ġ), a = A(Ë g + 2 Ė ġ + E g̈).
"""

from __future__ import annotations

import math

import numpy as np

from sim.scan.pieces import Direction, Segment
from sim.scan.spec import ScanSpec
from sim.types import FloatArray

Frame3 = tuple[FloatArray, FloatArray, FloatArray]  # (n, 3) position, velocity, acceleration
_ENVELOPE_LINES = 4  # the Lissajous envelope's ramps, in lines (half-cycles of u)


def _smoothstep(tau: FloatArray) -> Frame3:
    """The minimum-jerk rise 10τ³ − 15τ⁴ + 6τ⁵ on [0, 1] and its τ-derivatives."""
    t = np.clip(tau, 0.0, 1.0)
    e = t**3 * (10.0 - 15.0 * t + 6.0 * t * t)
    de = 30.0 * t * t * (1.0 - t) ** 2
    dde = 60.0 * t * (1.0 - t) * (1.0 - 2.0 * t)
    return e, de, dde


def _line_period_s(spec: ScanSpec, pixels_share: float) -> float:
    """1/R, or the line period that gives M pixels of τ in ``pixels_share`` of it."""
    if spec.line_rate_hz is not None:
        return 1.0 / spec.line_rate_hz
    assert spec.pixel_time_s is not None
    return spec.points_per_line * spec.pixel_time_s / pixels_share


class SpiralPath:
    """An Archimedean spiral of ``spec.lines`` rings (module docstring)."""

    def __init__(self, spec: ScanSpec) -> None:
        self.spec = spec
        period = _line_period_s(spec, 1.0)
        self.omega = 2.0 * math.pi / period
        self.ramp_s = (1.0 - spec.data_fraction) * period
        self.theta_up = 0.5 * self.omega * self.ramp_s  # θ turned by each ramp
        rings_s = spec.lines * period
        self.theta_end = 2.0 * self.theta_up + self.omega * rings_s
        self.duration_s = 2.0 * self.ramp_s + rings_s
        segs = [Segment("run_up", 0, None, False, 0.0, self.ramp_s)]
        for k in range(spec.lines):
            t0 = self.ramp_s + k * period
            segs.append(Segment("line", k, "forward", spec.forward_data, t0, t0 + period))
        segs.append(
            Segment("run_out", spec.lines - 1, None, False, self.ramp_s + rings_s, self.duration_s)
        )
        self.segments = tuple(segs)

    def _theta(self, t_s: FloatArray) -> Frame3:
        """θ, θ̇, θ̈ at t_s: ramp up, constant Ω, ramp down (parabolic θ̈ pulses)."""
        tr, om = self.ramp_s, self.omega
        cruise_end = self.duration_s - tr
        up = np.clip(t_s / tr, 0.0, 1.0)
        down = np.clip((t_s - cruise_end) / tr, 0.0, 1.0)
        mid = np.clip(t_s, tr, cruise_end) - tr
        th = om * tr * (up**3 - 0.5 * up**4) + om * mid
        th += om * tr * (down - down**3 + 0.5 * down**4)
        dth = om * (3 * up**2 - 2 * up**3) * (t_s < tr) + om * (tr <= t_s) * (t_s < cruise_end)
        dth += om * (1.0 - 3 * down**2 + 2 * down**3) * (t_s >= cruise_end) * (down < 1.0)
        ddth = (om / tr) * (6 * up - 6 * up**2) * (t_s < tr)
        ddth -= (om / tr) * (6 * down - 6 * down**2) * (t_s >= cruise_end)
        return th, dth, ddth

    def evaluate_frame(self, t_s: FloatArray) -> Frame3:
        """u, w, γ and their first two derivatives at t_s, each (n, 3)."""
        th, dth, ddth = self._theta(t_s)
        c, s, k = np.cos(th), np.sin(th), 1.0 / self.theta_end
        a_u, a_w = 0.5 * self.spec.size_um[0], 0.5 * self.spec.size_um[1]
        pos = np.column_stack([a_u * k * th * c, a_w * k * th * s])
        vel = np.column_stack([a_u * k * dth * (c - th * s), a_w * k * dth * (s + th * c)])
        acc = np.column_stack(
            [
                a_u * k * (ddth * (c - th * s) - dth**2 * (2 * s + th * c)),
                a_w * k * (ddth * (s + th * c) + dth**2 * (2 * c - th * s)),
            ]
        )
        return _with_gamma(self.spec, pos, vel, acc)


class LissajousPath:
    """A Lissajous figure of ``spec.lines`` half-cycles of u (module docstring)."""

    def __init__(self, spec: ScanSpec) -> None:
        self.spec = spec
        f = spec.data_fraction
        half = _line_period_s(spec, f)  # one line: a half-cycle of u
        n = spec.lines // 2
        self.omega_u = math.pi / half
        self.omega_w = self.omega_u * (n - 1) / n
        ramp = self.envelope_s = _ENVELOPE_LINES * half
        figure_s = spec.lines * half
        self.duration_s = 2.0 * ramp + figure_s
        segs = [Segment("run_up", 0, None, False, 0.0, ramp)]
        edge = 0.5 * (1.0 - f) * half
        for k in range(spec.lines):
            t0 = ramp + k * half
            direction: Direction = "forward" if k % 2 == 0 else "backward"
            data = spec.forward_data if k % 2 == 0 else spec.backward
            segs += [
                Segment("turnaround", k, direction, False, t0, t0 + edge),
                Segment("line", k, direction, data, t0 + edge, t0 + half - edge),
                Segment("turnaround", k, direction, False, t0 + half - edge, t0 + half),
            ]
        segs.append(
            Segment("run_out", spec.lines - 1, None, False, ramp + figure_s, self.duration_s)
        )
        self.segments = tuple(segs)

    def _envelope(self, t_s: FloatArray) -> Frame3:
        te = self.envelope_s
        e1, d1, dd1 = _smoothstep(t_s / te)
        e2, d2, dd2 = _smoothstep((self.duration_s - t_s) / te)
        # E = E_up · E_down; the two ramps never overlap (the figure lies between them)
        e = e1 * e2
        de = d1 * e2 / te - e1 * d2 / te
        dde = dd1 * e2 / te**2 + e1 * dd2 / te**2 - 2.0 * d1 * d2 / te**2
        return e, de, dde

    def evaluate_frame(self, t_s: FloatArray) -> Frame3:
        """u, w, γ and their first two derivatives at t_s, each (n, 3)."""
        e, de, dde = self._envelope(t_s)
        tp = t_s - self.envelope_s
        cols = []
        xu, xw = self.omega_u * tp, self.omega_w * tp
        for amp, om, gv, dg in (  # g, and dg/dx: d²g/dx² = −g for both
            (-0.5 * self.spec.size_um[0], self.omega_u, np.cos(xu), -np.sin(xu)),
            (0.5 * self.spec.size_um[1], self.omega_w, np.sin(xw), np.cos(xw)),
        ):
            dgv, ddgv = om * dg, -om * om * gv
            cols.append(
                (
                    amp * e * gv,
                    amp * (de * gv + e * dgv),
                    amp * (dde * gv + 2 * de * dgv + e * ddgv),
                )
            )
        pos = np.column_stack([cols[0][0], cols[1][0]])
        vel = np.column_stack([cols[0][1], cols[1][1]])
        acc = np.column_stack([cols[0][2], cols[1][2]])
        return _with_gamma(self.spec, pos, vel, acc)


def _with_gamma(spec: ScanSpec, pos: FloatArray, vel: FloatArray, acc: FloatArray) -> Frame3:
    """Append γ: held, or programmed as an affine function of w."""
    h = spec.size_um[1]
    k = spec.gamma_span_urad / h if h > 0 else 0.0
    return (
        np.column_stack([pos, spec.gamma_urad + k * pos[:, 1]]),
        np.column_stack([vel, k * vel[:, 1]]),
        np.column_stack([acc, k * acc[:, 1]]),
    )
