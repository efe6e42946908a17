"""Calibration: least squares recovers a known Jacobian, and eq. 5 from the simulated stage."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from sim import paper
from sim.calibration import Sweep, calibrate, fit_jacobian
from sim.plant import SimulatedStage


def test_fit_recovers_a_known_jacobian_and_its_standard_errors() -> None:
    """Synthetic sweeps with known noise: the estimate and its stated errors are right."""
    rng = np.random.default_rng(5)
    truth = paper.JACOBIAN_THEORETICAL
    sigma = np.array([0.01, 0.02, 0.5])
    levels = np.linspace(0, 10, 11)
    l_um = np.vstack([np.outer(levels, np.eye(3)[i]) for i in range(3)])
    z_scores = []
    for _ in range(200):
        pose = l_um @ truth.T + sigma * rng.standard_normal((len(l_um), 3))
        fit = fit_jacobian(Sweep(l_um, pose))
        z_scores.append((fit.jacobian - truth) / fit.stderr)
    z = np.array(z_scores)
    assert np.all(np.abs(z.mean(axis=0)) < 0.3)
    assert_allclose(z.std(axis=0), 1.0, atol=0.2)  # stated errors match the scatter
    assert_allclose(fit.residual_rms, sigma, rtol=0.5)


def test_fit_needs_more_points_than_unknowns() -> None:
    with pytest.raises(ValueError, match="more than 3"):
        fit_jacobian(Sweep(np.eye(3), np.eye(3)))


@pytest.mark.parametrize("seed", [1, 2])
def test_calibration_recovers_eq5_from_the_simulated_stage(seed: int) -> None:
    fit = calibrate(SimulatedStage(seed=seed), readings=10)
    z = (fit.jacobian - paper.JACOBIAN_EXPERIMENTAL) / fit.stderr
    assert np.all(np.abs(z) < 2.0)
    # and it is unmistakably not eq. 3: the real stage gives ~0.43 of the theory
    assert np.all(np.abs(fit.jacobian - paper.JACOBIAN_THEORETICAL) > 20 * fit.stderr)
    assert np.all(fit.stderr[2] < 0.01 * np.abs(fit.jacobian[2]))
    assert fit.n_points == 33
