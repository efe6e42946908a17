"""The twin's thresholds without scipy: normal and χ² quantiles, the CUSUM's run length."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats as scipy_stats

from sim.twin import stats

TAILS = (1e-3, 1e-6, 1e-10, 1e-12)


@pytest.mark.parametrize("tail", TAILS)
def test_normal_quantile_matches_scipy(tail: float) -> None:
    assert stats.normal_upper_quantile(tail) == pytest.approx(scipy_stats.norm.isf(tail), rel=1e-9)


@pytest.mark.parametrize("tail", TAILS)
@pytest.mark.parametrize(("dof", "within"), [(1, 1e-9), (10, 0.065), (50, 0.012), (150, 0.003)])
def test_wilson_hilferty_errs_high_by_at_most(dof: int, within: float, tail: float) -> None:
    """The module's claim: above the exact quantile (alarms rarer than asked), by at most
    ``within`` relative; one degree of freedom exact."""
    exact = scipy_stats.chi2.isf(tail, dof)
    q = stats.chi2_upper_quantile(dof, tail)
    assert exact * (1 - 1e-9) <= q <= exact * (1 + within)


def _cusum_run_lengths(h: float, k: float, mean: float, runs: int, seed: int) -> np.ndarray:
    """Monte Carlo run lengths of the one-sided CUSUM max(0, S + z − k) > h."""
    rng = np.random.default_rng(seed)
    s = np.zeros(runs)
    length = np.zeros(runs, dtype=int)
    alive = np.ones(runs, dtype=bool)
    step = 0
    while alive.any():
        step += 1
        z = rng.standard_normal(runs) + mean
        s = np.where(alive, np.maximum(0.0, s + z - k), s)
        ended = alive & (s > h)
        length[ended] = step
        alive &= ~ended
    return length


@pytest.mark.parametrize(("h", "k", "mean"), [(4.0, 0.5, 0.0), (5.0, 0.5, 0.0), (3.0, 1.0, 0.0),
                                              (8.0, 0.5, 1.0)])  # fmt: skip
def test_siegmund_run_length_matches_monte_carlo(h: float, k: float, mean: float) -> None:
    simulated = _cusum_run_lengths(h, k, mean, runs=4000, seed=7).mean()
    assert stats.cusum_arl(h, k, mean) == pytest.approx(simulated, rel=0.1)


@settings(max_examples=50, deadline=None)
@given(k=st.floats(0.1, 2.0), arl=st.floats(1e3, 1e12))
def test_cusum_threshold_round_trips(k: float, arl: float) -> None:
    h = stats.cusum_threshold(k, arl)
    assert h >= 0
    assert stats.cusum_arl(h, k) == pytest.approx(arl, rel=1e-6)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: stats.normal_upper_quantile(0.0), "tail probability"),
        (lambda: stats.normal_upper_quantile(1.5), "tail probability"),
        (lambda: stats.chi2_upper_quantile(0, 1e-3), "dof >= 1"),
        (lambda: stats.cusum_threshold(0.0, 100.0), "k > 0"),
        (lambda: stats.cusum_threshold(1.0, 0.5), "run length > 1"),
    ],
)
def test_bad_arguments_name_the_limit(call: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        call()  # type: ignore[operator]
