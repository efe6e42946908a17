"""Thresholds of the twin's tests from false-alarm rates, without scipy.

The tests compare statistics that are standard under normal operation (residuals divided
by the noise measured at connect) with quantiles of their null distributions:

- the normal quantile from the standard library (``statistics.NormalDist.inv_cdf``,
  Wichura's AS241, accurate to about 1e-16), taken from the lower tail so that a tail
  probability of 1e-12 is not lost to rounding;
- χ² quantiles by the Wilson–Hilferty cube-root approximation (Wilson & Hilferty 1931:
  (χ²_k / k)^(1/3) is close to normal with mean 1 − 2/(9k) and variance 2/(9k)). In
  the far tail it errs high, so a threshold is a little larger and alarms a little
  rarer than asked: against scipy, +1.2 % at 50 degrees of freedom (the step test's
  window of a gauge at 1 kHz) and +6 % at 10, at a tail probability of 1e-12 (a test
  holds it to these). One degree of freedom is exact: χ²₁ is the square of a normal;
- the CUSUM decision interval h for an in-control average run length, by Siegmund's
  approximation (Siegmund 1985, *Sequential Analysis*, eq. 2.56): for the one-sided
  CUSUM S = max(0, S + z − k) of unit-variance z with mean μ,
  ARL ≈ (exp(−2Δb) + 2Δb − 1) / (2Δ²), Δ = μ − k, b = h + 1.166.
"""

from __future__ import annotations

import math
from statistics import NormalDist

_STD = NormalDist()
_SIEGMUND_OFFSET = 1.166  # b = h + 1.166: the overshoot correction of the boundary


def normal_upper_quantile(tail: float) -> float:
    """z with P(Z > z) = ``tail`` for a standard normal Z (0 < tail < 1)."""
    if not 0.0 < tail < 1.0:
        raise ValueError(f"require a tail probability in (0, 1), got {tail}")
    return -_STD.inv_cdf(tail)


def chi2_upper_quantile(dof: int, tail: float) -> float:
    """q with P(χ²_dof > q) ≈ ``tail``: Wilson–Hilferty (module docstring); exact for 1."""
    if dof < 1:
        raise ValueError(f"require dof >= 1, got {dof}")
    if dof == 1:
        return normal_upper_quantile(0.5 * tail) ** 2
    z = normal_upper_quantile(tail)
    v = 2.0 / (9.0 * dof)
    return dof * max(1.0 - v + z * math.sqrt(v), 0.0) ** 3


def cusum_arl(h: float, k: float, mean: float = 0.0) -> float:
    """Siegmund's average run length (samples) of a one-sided CUSUM with reference k and
    decision interval h, for unit-variance samples of the given mean (module docstring)."""
    delta = mean - k
    b = h + _SIEGMUND_OFFSET
    if abs(delta) < 1e-9:
        return b * b
    return (math.exp(-2.0 * delta * b) + 2.0 * delta * b - 1.0) / (2.0 * delta * delta)


def cusum_threshold(k: float, arl_samples: float) -> float:
    """The decision interval h whose in-control ARL (Siegmund) is ``arl_samples``, by
    bisection: the ARL grows monotonically with h."""
    if not k > 0:
        raise ValueError(f"require a CUSUM reference k > 0 (in σ), got {k}")
    if not arl_samples > 1:
        raise ValueError(f"require an average run length > 1 sample, got {arl_samples}")
    lo, hi = 0.0, 1.0
    while cusum_arl(hi, k) < arl_samples:
        hi *= 2.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if cusum_arl(mid, k) < arl_samples:
            lo = mid
        else:
            hi = mid
    return hi
