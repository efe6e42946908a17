"""The numbers of ``sim.scan.limits`` derived from the simulated plant.

Verification and the feed-forward use constants (a hardware stage process loads no
simulator); these functions compute them from ``PlantParams`` and the tests hold the
constants to them.

**Servo model.** ``sim.experiments.bode.linearise`` gives the inner loop (10 kHz servo
periods: gauge, notched integral servo, amplifier, the mechanism's exact ZOH) as a
discrete system s⁺ = A s + B r, pose = C s; with targets J⁻¹·r its response to a pose
reference is H(z) = C (zI − A)⁻¹ B J⁻¹. With z = e^{sT}, (zI − A)⁻¹ =
M − sT M² + s² T² (M³ − M²/2) + O(s³), M = (I − A)⁻¹, so H = H₀ + H₁ s + H₂ s² with
H₀ = C M B J⁻¹, H₁ = −T C M² B J⁻¹, H₂ = T² C (M³ − M²/2) B J⁻¹. The loop's hold of each
streamed reference for Δ = 1/rate is Z(s) = (1 − e^{−sΔ})/(sΔ), whose inverse is
1 + sΔ/2 + s²Δ²/12 + O(s³). The feed-forward's m₁, m₂ are the diagonal of the series of
(H Z)⁻¹: with F₀ = H₀⁻¹, F₁ = −F₀ H₁ F₀, F₂ = −F₀ (H₂ F₀ + H₁ F₁), m₁ = F₁ + Δ/2 and
m₂ = F₂ + F₁ Δ/2 + Δ²/12 (the off-diagonal terms are below 0.3 % of the diagonal).

**Bands.** The residual R(f) = 1 − H Z F on the diagonal, F = 1 + m₁ jω + m₂ (jω)² or 1;
the band is where |R| first reaches 1 (bisection on a log grid to 0.1 Hz).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from sim.experiments.bode import LoopModel, linearise
from sim.plant import PlantParams, SimulatedStage
from sim.plant.mechanics import build_mechanism, modal_frequencies_hz
from sim.scan.limits import ServoModel
from sim.types import FloatArray

Triple = tuple[float, float, float]


def _series(m: LoopModel) -> tuple[FloatArray, FloatArray]:
    """F₁, F₂ (3x3, s and s²) of the inverse of the servo's H(s) to second order."""
    t = 1.0 / m.rate_hz
    n = m.a.shape[0]
    inv = np.linalg.inv(np.eye(n) - m.a)
    rhs = m.b @ np.linalg.inv(m.jacobian)
    h0 = m.c_pose @ inv @ rhs
    h1 = -t * m.c_pose @ inv @ inv @ rhs
    h2 = t * t * m.c_pose @ (inv @ inv @ inv - 0.5 * inv @ inv) @ rhs
    f0 = np.linalg.inv(h0)
    f1 = -f0 @ h1 @ f0
    f2 = -f0 @ (h2 @ f0 + h1 @ f1)
    return f1, f2


def _residual(
    m: LoopModel, f_hz: FloatArray, dt_s: float, ff: tuple[FloatArray, FloatArray] | None
) -> FloatArray:
    """|1 − H Z F| per DOF, (n_f, 3)."""
    h = np.einsum("fii->fi", m.response(f_hz, m.c_pose))
    w = 2j * np.pi * f_hz
    z = (1.0 - np.exp(-w * dt_s)) / (w * dt_s)
    f = np.ones_like(h)
    if ff is not None:
        f = 1.0 + w[:, None] * ff[0] + (w[:, None] ** 2) * ff[1]
    return np.asarray(np.abs(1.0 - h * z[:, None] * f), dtype=np.float64)


def _band(m: LoopModel, dt_s: float, ff: tuple[FloatArray, FloatArray] | None) -> Triple:
    top = 0.49 * m.rate_hz
    grid = np.geomspace(1.0, top, 2000)
    r = _residual(m, grid, dt_s, ff)
    out = []
    for i in range(3):
        above = np.nonzero(r[:, i] >= 1.0)[0]
        if not len(above):
            out.append(top)
            continue
        lo, hi = grid[max(above[0] - 1, 0)], grid[above[0]]
        while hi - lo > 0.1:
            mid = 0.5 * (lo + hi)
            if _residual(m, np.array([mid]), dt_s, ff)[0, i] >= 1.0:
                hi = mid
            else:
                lo = mid
        out.append(float(hi))
    return (out[0], out[1], out[2])


def servo_model(params: PlantParams | None = None, loop_rate_hz: float = 1000.0) -> ServoModel:
    """The ``ServoModel`` of the plant ``params`` streamed at loop_rate_hz (module docstring)."""
    p = params if params is not None else PlantParams()
    m = linearise(p)
    dt = 1.0 / loop_rate_hz
    f1, f2 = (np.diag(a) for a in _series(m))
    m1 = f1 + 0.5 * dt
    m2 = f2 + 0.5 * dt * f1 + dt * dt / 12.0
    ff = (m1, m2)
    modes = modal_frequencies_hz(build_mechanism(p))
    return ServoModel(
        loop_rate_hz=loop_rate_hz,
        lag_s=(float(m1[0]), float(m1[1]), float(m1[2])),
        lag2_s2=(float(m2[0]), float(m2[1]), float(m2[2])),
        follow_band_hz=_band(m, dt, ff),
        plain_band_hz=_band(m, dt, None),
        first_mode_hz=float(modes[0]),
    )


def drive_slopes_v_per_um(params: PlantParams | None = None) -> tuple[float, float]:
    """(small-signal, static) volts per µm of extension as the strain gauge reads it (the
    extension the kinematic models map), the most any PZT needs.

    Static: from rest to the stroke's top on the rising branch. Small-signal: a reversal,
    0.1 µm down after rising from rest to mid-stroke (the play operators then hold).
    Measured on the simulated plant without noise, every target settled for 50 ms.
    """
    p = replace(
        params if params is not None else PlantParams(),
        sensor_noise=(0.0, 0.0, 0.0),
        strain_noise_um=0.0,
    )
    top, mid = p.stroke.max_um, 0.5 * (p.stroke.min_um + p.stroke.max_um)
    r_top = SimulatedStage(p).advance([top] * 3, 0.05)
    static = float(np.max(np.array(r_top.voltage_v) / np.array(r_top.strain_um)))
    stage = SimulatedStage(p)
    r0 = stage.advance([mid] * 3, 0.05)
    r1 = stage.advance([mid - 0.1] * 3, 0.05)
    dv = np.array(r0.voltage_v) - np.array(r1.voltage_v)
    dl = np.array(r0.strain_um) - np.array(r1.strain_um)
    return float(np.max(dv / dl)), static
