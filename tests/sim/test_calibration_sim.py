"""Calibration on the simulated stage: eq. 5 from sweeps, the quadratic model from the
random design beating eq. 5 held out, and the open-loop runner matching the controller's."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from sim import paper
from sim.calibration import EQ5, fit, sweep_design
from sim.controller import ControllerConfig
from sim.engine_kernel import KernelSession
from sim.experiments.calibrate import (
    RunSettings,
    calibration_experiment,
    design_targets,
    measure,
    open_loop_points,
)
from sim.experiments.random_points import draw_points, run_loop
from sim.plant import DEFAULT_STROKE
from sim.types import POSE_FIELDS


@pytest.mark.parametrize("seed", [1, 2])
def test_sweeps_recover_eq5_from_the_simulated_stage(seed: int) -> None:
    stage = KernelSession(seed=seed)
    l_um, pose = measure(stage, sweep_design(stage.stroke, 1.0, 1), readings=10)
    f = fit(l_um, pose, "linear")
    z = (f.coefficients - paper.JACOBIAN_EXPERIMENTAL) / f.stderr
    assert np.all(np.abs(z) < 2.0)
    # and it is unmistakably not eq. 3: the real stage gives ~0.43 of the theory
    assert np.all(np.abs(f.coefficients - paper.JACOBIAN_THEORETICAL) > 20 * f.stderr)
    assert f.n_points == 63


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_quadratic_from_the_random_design_at_least_halves_eq5_held_out(seed: int) -> None:
    run = calibration_experiment(RunSettings(design="random", model="quadratic", seed=seed))
    eq5, ours = run.calibration.validation["eq5"], run.calibration.validation["identified"]
    for dof in POSE_FIELDS:
        assert ours[dof] < 0.5 * eq5[dof], dof
    # and in Table III's open loop, on the true pose (probe noise aside)
    t_eq5 = run.open_loop["eq5"].mean_true_abs_error
    t_ours = run.open_loop["identified"].mean_true_abs_error
    assert all(o < 0.5 * e for o, e in zip(t_ours, t_eq5, strict=True))


def test_sweeps_calibration_reports_eq5_beside_the_identified_jacobian() -> None:
    run = calibration_experiment(RunSettings(design="sweeps", repeats=1, readings=5))
    doc = run.to_dict()
    assert doc["design"] == "sweeps"
    assert doc["source"] == "sim"
    assert doc["fit"]["model"]["kind"] == "linear"
    assert doc["fit"]["n_points"] == 63
    assert set(doc["validation"]) == {"eq5", "identified"}
    # sweeps see what eq. 5 sees: their fit is no better held out (the circularity)
    v = doc["validation"]
    assert v["identified"]["gamma_urad"] == pytest.approx(v["eq5"]["gamma_urad"], rel=0.3)


def test_quadratic_from_sweeps_is_refused() -> None:
    with pytest.raises(ValueError, match="random design"):
        calibration_experiment(RunSettings(design="sweeps", model="quadratic", readings=2))


def test_unknown_design_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown design 'grid'"):
        design_targets("grid", DEFAULT_STROKE, 1)


def test_open_loop_runner_is_the_controllers_open_loop() -> None:
    """Feed-forward through eq. 5 held for 0.3 s reaches the same true poses as the
    controller in open mode (same stage seed, same strain-noise stream)."""
    points = draw_points(6, 4, EQ5)
    ours = open_loop_points(EQ5, points, seed=4)
    ref = run_loop(points, "open", 4, config=ControllerConfig(jacobian=EQ5.jacobian))
    assert_allclose(
        np.array(ours.mean_true_abs_error), np.array(ref.mean_true_abs_error), rtol=0.05
    )
