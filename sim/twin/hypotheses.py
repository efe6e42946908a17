"""Which signal a residual points at: generalised likelihood ratios over fault signatures.

A fault adds θ·s_t to the residual, with s_t a known signature: a probe's offset adds
e_j (a constant in probe j); a probe's gain error adds e_j·d_j(t), d_j its displacement
from the stand-off; an actuator whose platform motion falls short of its gauge (stroke
lost after the gauge) adds (∂gaps/∂l_i)·l_i(t); a stiffer or softer mechanism scales
every displacement, d(t). With the residual's covariance Σ/ω_t (Σ measured at rest, ω_t
smaller while the stage moves) the least-squares θ and its likelihood ratio are

    θ̂ = N / I,   T = N² / I,   N = Σ_t ω_t s_tᵀ Σ⁻¹ r_t,   I = Σ_t ω_t s_tᵀ Σ⁻¹ s_t,

T ~ χ²₁ without a fault (a GLR test; Basseville & Nikiforov 1993, *Detection of Abrupt
Changes*, ch. 7). The signature with the largest T names the signal. The gain tests
(``sim.twin.gain``) fit a free constant offset beside θ, so that a probe that drifts is
not taken for one whose gain changed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.types import FloatArray

PROBES = ("probe_1", "probe_2", "probe_3")
GAUGES = ("gauge_1", "gauge_2", "gauge_3")
AXES = ("x", "y", "gamma")
# the probe residual's gain hypotheses, in the order of ``gain_signatures``
GAIN_SIGNALS = (*PROBES, "pzt_1", "pzt_2", "pzt_3", "stiffness")
# and every hypothesis a step in the probes may be: offsets first, then the gains
STEP_SIGNALS = (*PROBES, *GAIN_SIGNALS)
_TINY = 1e-300


@dataclass(frozen=True)
class Fit:
    """θ̂, T and the information Σ ω sᵀΣ⁻¹s of each hypothesis, (H,) each, and the
    residual's own Σ ω rᵀΣ⁻¹r (what a hypothesis leaves unexplained is this less its T)."""

    theta: FloatArray
    t_stat: FloatArray
    information: FloatArray
    total: FloatArray  # (1,) for a vector residual, (C,) for scalar channels

    def best(self) -> int:
        return int(np.argmax(self.t_stat))


def gain_signatures(
    displacement_um: FloatArray, gauges_um: FloatArray, probe_per_actuator: FloatArray
) -> FloatArray:
    """The gain hypotheses' signatures (W, 7, 3) of W rows: probe j's gain (e_j d_j), each
    actuator's stroke after the gauge (∂gaps/∂l_i · l_i) and the mechanism's (d)."""
    w = displacement_um.shape[0]
    s = np.zeros((w, 7, 3))
    idx = np.arange(3)
    s[:, idx, idx] = displacement_um
    s[:, 3:6, :] = gauges_um[:, :, None] * probe_per_actuator.T[None, :, :]
    s[:, 6, :] = displacement_um
    return s


def step_signatures(gains: FloatArray) -> FloatArray:
    """The step hypotheses' signatures (W, 10, 3): the three offsets, then the gains."""
    w = gains.shape[0]
    offsets = np.broadcast_to(np.eye(3), (w, 3, 3))
    return np.concatenate([offsets, gains], axis=1)


def fit(
    residual: FloatArray, signatures: FloatArray, weight: FloatArray, inv_cov: FloatArray
) -> Fit:
    """θ̂ and T of each signature (W, H, 3) for the residual (W, 3), rows weighted by ω
    (W,) on the rest inverse covariance (3, 3)."""
    sq = signatures @ inv_cov  # (W, H, 3)
    num = np.einsum("k,khc,kc->h", weight, sq, residual)
    den = np.maximum(np.einsum("k,khc,khc->h", weight, sq, signatures), _TINY)
    total = np.einsum("k,kc,cd,kd->", weight, residual, inv_cov, residual).reshape(1)
    return Fit(num / den, num * num / den, den, total)


@dataclass(frozen=True)
class Naming:
    """Which signal a probe fault points at, its size (unit: "um" for a probe's offset,
    "ratio" for a gain) and whether the rows decided it."""

    signal: str
    estimate: float
    unit: str
    decisive: bool


def name_probe_fault(
    residual: FloatArray,
    displacement_um: FloatArray,
    gauges_um: FloatArray,
    weight: FloatArray,
    inv_cov: FloatArray,
    probe_per_actuator: FloatArray,
    margin: float,
) -> Naming:
    """The signal a step or a drift in the probe residual (W, 3) points at.

    Each signal's T is the largest of its signatures' (a probe: its offset and its gain).
    The rows decide when the best signal's T beats every other signal's by ``margin``
    (a likelihood ratio of exp(margin/2)); until then the simpler explanation is given:
    an offset, unless a gain's T beats the best offset's by the margin."""
    gains = gain_signatures(displacement_um, gauges_um, probe_per_actuator)
    f = fit(residual, step_signatures(gains), weight, inv_cov)
    names = np.array(STEP_SIGNALS)
    per_signal = {n: float(f.t_stat[names == n].max()) for n in dict.fromkeys(STEP_SIGNALS)}
    ranked = sorted(per_signal.values(), reverse=True)
    decisive = ranked[0] - ranked[1] > margin
    offset = int(np.argmax(f.t_stat[:3]))
    gain = 3 + int(np.argmax(f.t_stat[3:]))
    if f.t_stat[gain] - f.t_stat[offset] > margin:
        return Naming(STEP_SIGNALS[gain], float(f.theta[gain]), "ratio", decisive)
    return Naming(STEP_SIGNALS[offset], float(f.theta[offset]), "um", decisive)
