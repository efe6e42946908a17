"""Calibration as pure functions: designs, least squares with honest errors, validation."""

from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from sim import paper
from sim.calibration import (
    EQ5,
    calibrate,
    fit,
    holdout_points,
    open_loop_error,
    random_design,
    regressors,
    split,
    sweep_design,
    validation,
)
from sim.models import KinematicModel, LinearModel, QuadraticModel
from sim.workspace import StrokeRange

BOX = StrokeRange(0.0, 10.0)
SIGMA = np.array([0.01, 0.02, 0.5])  # probe-like noise, µm µm µrad
TRUE_C = np.array(
    [
        [2.0e-3, -1.0e-3, 0.5e-3, -1.5e-3, 0.8e-3, 1.2e-3],
        [-1.2e-3, 0.7e-3, -0.4e-3, 1.8e-3, -0.9e-3, 1.0e-3],
        [0.09, 0.03, 0.03, -0.07, 0.03, 0.08],
    ]
)
TRUTH = QuadraticModel(paper.JACOBIAN_EXPERIMENTAL, TRUE_C, BOX)


def _noisy(l_um: np.ndarray, rng: np.random.Generator, model: KinematicModel = TRUTH) -> np.ndarray:
    return model.forward(l_um) + SIGMA * rng.standard_normal(l_um.shape)


# ----- designs -----
def test_sweep_design_is_figure5_up_and_down_with_repeats() -> None:
    d = sweep_design(BOX, step_um=1.0, repeats=2)
    cycle = np.r_[np.arange(0.0, 11.0), np.arange(9.0, -1.0, -1.0)]  # 0…10…0, 21 steps
    assert d.shape == (2 * 3 * 21, 3)
    for block, rows in enumerate(d.reshape(6, 21, 3)):
        pzt = block % 3
        assert_allclose(rows[:, pzt], cycle)
        assert np.all(np.delete(rows, pzt, axis=1) == 0.0)  # the others stay at rest


def test_sweep_design_reaches_the_top_when_the_step_does_not_divide_the_stroke() -> None:
    d = sweep_design(BOX, step_um=3.0, repeats=1)
    assert_allclose(d[:7, 0], [0, 3, 6, 9, 10, 9, 6])
    assert d.max() == 10.0


@pytest.mark.parametrize(("step", "repeats"), [(0.0, 1), (11.0, 1), (1.0, 0), (np.nan, 1)])
def test_sweep_design_refuses_bad_steps(step: float, repeats: int) -> None:
    with pytest.raises(ValueError, match="require"):
        sweep_design(BOX, step, repeats)


def test_random_design_is_a_latin_hypercube_filling_the_box() -> None:
    n = 60
    d = random_design(BOX, n, seed=3)
    assert d.shape == (n, 3)
    assert d.min() >= 0.0
    assert d.max() <= 10.0
    for axis in range(3):  # exactly one point in each of n slices of every axis
        assert sorted(np.floor(d[:, axis] / 10.0 * n).astype(int)) == list(range(n))
    assert_allclose(random_design(BOX, n, seed=3), d)
    assert not np.allclose(random_design(BOX, n, seed=4), d)


def test_maximin_spreads_the_points_better_than_one_hypercube() -> None:
    def min_dist(d: np.ndarray) -> float:
        dd = np.linalg.norm(d[:, None] - d[None], axis=-1)
        return float(dd[np.triu_indices(len(d), 1)].min())

    one = [min_dist(random_design(BOX, 40, seed=s, candidates=1)) for s in range(10)]
    best = [min_dist(random_design(BOX, 40, seed=s, candidates=20)) for s in range(10)]
    assert np.mean(best) > 1.15 * np.mean(one)
    assert min(best) > min(one)


@pytest.mark.parametrize(("n", "candidates"), [(9, 20), (60, 0)])
def test_random_design_refuses_bad_sizes(n: int, candidates: int) -> None:
    with pytest.raises(ValueError, match="require"):
        random_design(BOX, n, 1, candidates)


def test_holdout_points_keep_the_margin() -> None:
    h = holdout_points(BOX, 500, seed=1, margin_um=0.5)
    assert h.min() >= 0.5
    assert h.max() <= 9.5
    with pytest.raises(ValueError, match="margin"):
        holdout_points(BOX, 5, 1, margin_um=5.0)


# ----- fit -----
def test_linear_fit_recovers_a_known_jacobian_and_its_standard_errors() -> None:
    """Synthetic sweeps with known noise: the estimate and its stated errors are right."""
    rng = np.random.default_rng(5)
    truth = LinearModel(paper.JACOBIAN_THEORETICAL)
    l_um = sweep_design(BOX, 1.0, 1)
    z = []
    for _ in range(200):
        f = fit(l_um, _noisy(l_um, rng, truth), "linear")
        z.append((f.coefficients - truth.jacobian) / f.stderr)
    zs = np.array(z)
    assert np.all(np.abs(zs.mean(axis=0)) < 0.3)
    assert_allclose(zs.std(axis=0), 1.0, atol=0.2)  # stated errors match the scatter
    assert_allclose(np.array(f.residual_rms), SIGMA, rtol=0.5)
    assert isinstance(f.model, LinearModel)
    assert_allclose(f.model.jacobian, f.coefficients)


def test_quadratic_fit_recovers_the_products_and_their_standard_errors() -> None:
    rng = np.random.default_rng(6)
    l_um = random_design(BOX, 60, seed=1)
    truth_coef = np.hstack([TRUTH.linear, TRUTH.quadratic])
    z = []
    for _ in range(200):
        f = fit(l_um, _noisy(l_um, rng), "quadratic", BOX)
        z.append((f.coefficients - truth_coef) / f.stderr)
    zs = np.array(z)
    assert f.coefficients.shape == f.stderr.shape == (3, 9)
    assert np.all(np.abs(zs.mean(axis=0)) < 0.3)
    assert_allclose(zs.std(axis=0), 1.0, atol=0.2)
    assert isinstance(f.model, QuadraticModel)
    assert f.model.box == BOX
    assert_allclose(f.model.quadratic, f.coefficients[:, 3:])


def test_sweeps_cannot_identify_the_cross_terms() -> None:
    """Single-PZT sweeps never move two PZTs together: l_i l_j is only gauge noise."""
    rng = np.random.default_rng(7)
    l_um = sweep_design(BOX, 1.0, 2)
    l_um = l_um + 0.0005 * rng.standard_normal(l_um.shape)  # the gauge noise at rest
    pose = _noisy(l_um, rng)
    with pytest.raises(ValueError, match="use the random design"):
        fit(l_um, pose, "quadratic")
    assert fit(l_um, pose, "linear").n_points == len(l_um)


@pytest.mark.parametrize(
    ("l_um", "pose", "message"),
    [
        (np.ones((3, 3)), np.ones((3, 3)), "more than 3 points"),
        (np.ones((5, 3)), np.ones((4, 3)), r"both be \(n, 3\)"),
        (np.ones((5, 2)), np.ones((5, 2)), r"both be \(n, 3\)"),
        (np.full((5, 3), np.nan), np.ones((5, 3)), "finite"),
    ],
)
def test_fit_refuses_bad_data(l_um: np.ndarray, pose: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        fit(l_um, pose, "linear")


def test_fit_refuses_an_unknown_model_and_too_few_points_for_a_quadratic() -> None:
    l_um = random_design(BOX, 10, seed=1)
    with pytest.raises(ValueError, match="unknown model 'cubic'"):
        fit(l_um, TRUTH.forward(l_um), "cubic")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="more than 9 points"):
        fit(l_um[:9], TRUTH.forward(l_um[:9]), "quadratic")


def test_regressors_are_l_then_the_products() -> None:
    x = regressors(np.array([[1.0, 2.0, 3.0]]), "quadratic")
    assert_allclose(x, [[1, 2, 3, 1, 2, 3, 4, 6, 9]])


# ----- validation -----
def test_open_loop_error_is_the_mean_prediction_error() -> None:
    l_um = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    pose = EQ5.forward(l_um) + np.array([[0.1, -0.2, 3.0], [-0.3, 0.0, -1.0]])
    err = open_loop_error(EQ5, l_um, pose)
    assert_allclose(np.array(err), [0.2, 0.1, 2.0])


def test_calibrate_validates_held_out_and_the_quadratic_halves_eq5() -> None:
    rng = np.random.default_rng(8)
    l_fit = random_design(BOX, 60, seed=2)
    l_out = holdout_points(BOX, 40, seed=9)
    cal = calibrate(l_fit, _noisy(l_fit, rng), l_out, _noisy(l_out, rng), "quadratic", BOX)
    assert set(cal.validation) == {"eq5", "identified"}
    eq5, ours = cal.validation["eq5"], cal.validation["identified"]
    for dof, sigma in zip(eq5, SIGMA, strict=True):
        assert ours[dof] < 0.5 * eq5[dof]
        assert ours[dof] < 1.5 * 0.8 * sigma  # the noise floor: mean |N(0, σ)| = 0.8σ
    doc = json.loads(json.dumps(cal.to_dict()))
    assert doc["n_holdout"] == 40
    assert doc["fit"]["model"]["kind"] == "quadratic"
    assert doc["fit"]["terms"][3:] == ["l1*l1", "l1*l2", "l1*l3", "l2*l2", "l2*l3", "l3*l3"]


def test_validation_reports_every_model_on_the_same_points() -> None:
    l_um = holdout_points(BOX, 5, seed=1)
    out = validation({"a": EQ5, "b": TRUTH}, l_um, TRUTH.forward(l_um))
    assert out["b"] == {"x_um": 0.0, "y_um": 0.0, "gamma_urad": 0.0}
    assert out["a"]["gamma_urad"] > 0


def test_split_partitions_the_rows() -> None:
    fit_idx, out_idx = split(100, 0.25, seed=1)
    assert len(out_idx) == 25
    assert len(fit_idx) == 75
    assert sorted(np.r_[fit_idx, out_idx].tolist()) == list(range(100))
    with pytest.raises(ValueError, match="holdout_fraction"):
        split(100, 1.0, 1)
    with pytest.raises(ValueError, match="cannot be split"):
        split(1, 0.5, 1)
