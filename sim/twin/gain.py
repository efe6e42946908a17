"""The gain tests from the kernel's running sums (``sim.twin.kernel``, ``G_*``).

Over any window the sums are the difference of two rows' running sums, so a test costs a
few operations on ~60 numbers whatever the window's length. With a free offset fitted
beside the gain (``sim.twin.hypotheses.fit``, centred), for weights w, regressor s and
residual r over the window,

    N = Σ w sᵀQr − (Σ w s)ᵀ Q (Σ w r) / Σ w,   I = Σ w sᵀQs − (Σ w s)ᵀ Q (Σ w s) / Σ w,

θ̂ = N / I and T = N² / I (Q = 1 for a gauge, the probes' Σ⁻¹ for them); what is left
unexplained is Σ w rᵀQr − (Σ w r)ᵀ Q (Σ w r) / Σ w − T.
"""

from __future__ import annotations

import numpy as np

from sim.twin import hypotheses as hyp
from sim.twin import kernel as kn
from sim.twin.hypotheses import Fit
from sim.types import FloatArray

_TINY = 1e-300


_GAUGE_COLS = kn.G_GAUGE + 6 * np.arange(3)[:, None] + np.arange(6)[None, :]


def fit_gauges(sums: FloatArray) -> Fit:
    """The three gauges' gain fits, (3,) each, from their windows' sums: ``sums`` (3,
    kernel.N_GAIN), row g the window of gauge g."""
    w, x, r, xx, xr, rr = sums[np.arange(3)[:, None], _GAUGE_COLS].T
    num = xr - x * r / w
    den = np.maximum(xx - x * x / w, _TINY)
    return Fit(num / den, num * num / den, den, rr - r * r / w)


def fit_probes(sums: FloatArray, inv_cov: FloatArray) -> Fit:
    """The probes' fit of each gain signature (``hypotheses.GAIN_SIGNALS``) from the
    window's sums (kernel.N_GAIN,); ``total`` (1,)."""
    p = sums[kn.G_PROBE : kn.G_HYP]
    w, r, rqr = p[0], p[1:4], p[4]
    hyps = sums[kn.G_HYP : kn.N_GAIN].reshape(len(hyp.GAIN_SIGNALS), 5)
    s, sqr, sqs = hyps[:, 0:3], hyps[:, 3], hyps[:, 4]
    qr = inv_cov @ r
    num = sqr - s @ qr / w
    den = np.maximum(sqs - np.einsum("hc,cd,hd->h", s, inv_cov, s) / w, _TINY)
    return Fit(num / den, num * num / den, den, np.array([rqr - r @ qr / w]))
