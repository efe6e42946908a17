"""Discrete filters shared by the plant's inner servo and the analysis of its loop.

Numerics only (no numba, no plant): the stage process imports this without the simulator.
"""

from __future__ import annotations

import math

Biquad = tuple[float, float, float, float, float]  # b0, b1, b2, a1, a2 (a0 = 1)
# A pass-through biquad: the notch switched off.
IDENTITY: Biquad = (1.0, 0.0, 0.0, 0.0, 0.0)


def notch(f_hz: float, zeta_zero: float, zeta_pole: float, rate_hz: float) -> Biquad:
    """Notch (s² + 2ζ_z ω s + ω²)/(s² + 2ζ_p ω s + ω²) at f_hz, by the bilinear transform
    prewarped at f_hz so the discrete notch sits exactly there; unity gain at DC.

    ``f_hz == 0`` is no notch (``IDENTITY``). ζ_z < ζ_p gives the depth
    (|H(f)| = ζ_z/ζ_p), ζ_p its width.
    """
    if f_hz == 0.0:
        return IDENTITY
    if not (0.0 < f_hz < rate_hz / 2.0):
        raise ValueError(f"notch frequency must be in (0, {rate_hz / 2:g}) Hz, got {f_hz:g}")
    if not (0.0 <= zeta_zero < zeta_pole):
        raise ValueError("require 0 <= zeta_zero < zeta_pole")
    w = 2.0 * math.pi * f_hz
    k = w / math.tan(w / (2.0 * rate_hz))
    a0 = k * k + 2.0 * zeta_pole * w * k + w * w
    b0 = (k * k + 2.0 * zeta_zero * w * k + w * w) / a0
    b1 = 2.0 * (w * w - k * k) / a0  # equal to a1: numerator and denominator share ω²
    b2 = (k * k - 2.0 * zeta_zero * w * k + w * w) / a0
    a2 = (k * k - 2.0 * zeta_pole * w * k + w * w) / a0
    return (b0, b1, b2, b1, a2)


def steady_state(f: Biquad, value: float) -> tuple[float, float]:
    """Direct-form-II-transposed state of ``f`` resting at a constant input ``value``
    (unity DC gain: the output equals the input), for a bumpless start."""
    b0, _, b2, _, a2 = f
    return ((1.0 - b0) * value, (b2 - a2) * value)
