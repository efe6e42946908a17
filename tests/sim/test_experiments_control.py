"""The control experiments: Tables II/III's protocol, calibration, step response."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from sim import paper
from sim.controller import Controller
from sim.experiments.random_points import (
    DEFAULT_SETTLE_S,
    RandomPointsResult,
    draw_points,
    random_points,
    table3_ratio,
)
from sim.linear import LinearKinematics
from sim.plant import DEFAULT_STROKE, SimulatedStage
from sim.plant.closed_loop import ClosedLoop
from sim.types import POSE_FIELDS, Pose

EQ5 = LinearKinematics(paper.JACOBIAN_EXPERIMENTAL)


@given(n=st.integers(1, 30), seed=st.integers(0, 2**31))
@settings(max_examples=25, deadline=None)
def test_drawn_points_are_reachable_with_margin(n: int, seed: int) -> None:
    points = draw_points(n, seed)
    assert len(points) == n
    ext = EQ5.inverse(np.array(points))
    assert np.all(ext >= DEFAULT_STROKE.min_um + 0.5 - 1e-9)
    assert np.all(ext <= DEFAULT_STROKE.max_um - 0.5 + 1e-9)
    assert draw_points(n, seed) == points


def test_default_stroke_reaches_table2_and_the_quoted_workspace() -> None:
    gammas = [row[0] for row in paper.TABLE2_GAMMA_URAD]
    full = EQ5.forward([DEFAULT_STROKE.max_um] * 3)[2]
    assert_allclose(full, paper.QUOTED_WORKSPACE_GAMMA_URAD, rtol=0.01)
    assert min(gammas) > full


@pytest.fixture(scope="module")
def table3() -> RandomPointsResult:
    return random_points(n=11, seed=1)


@pytest.mark.parametrize("mode", ["open", "closed"])
@pytest.mark.parametrize("dof", range(3), ids=POSE_FIELDS)
def test_table3_within_factor_two_of_the_paper(
    table3: RandomPointsResult, mode: str, dof: int
) -> None:
    assert 0.5 <= table3_ratio(table3)[mode][dof] <= 2.0


def test_table3_closed_loop_five_times_better_and_true_error_smaller(
    table3: RandomPointsResult,
) -> None:
    open_, closed = table3.loops["open"], table3.loops["closed"]
    assert np.all(5 * np.array(closed.mean_abs_error) < np.array(open_.mean_abs_error))
    # Closed loop: the reading's noise dominates what it reports; the truth is better.
    assert np.all(np.array(closed.mean_true_abs_error) < np.array(closed.mean_abs_error))
    d = table3.to_dict()
    assert set(d) == {"seed", "n", "simulated_s", "loops"}
    point = d["loops"]["open"]["points"][0]
    assert set(point) == {"desired", "measured", "true", "abs_error"}
    assert set(point["abs_error"]) == set(POSE_FIELDS)
    assert d["simulated_s"] == pytest.approx(11 * DEFAULT_SETTLE_S * 2)


def test_short_run_of_one_loop() -> None:
    result = random_points(n=3, seed=2, loops=("closed",), settle_s=0.2)
    assert set(result.loops) == {"closed"}
    assert len(result.loops["closed"].points) == 3


@pytest.mark.parametrize("mode", ["open", "closed"])
def test_fused_kernel_reproduces_the_step_by_step_loop(mode: str) -> None:
    finals = []
    for fused in (False, True):
        stage, ctrl = SimulatedStage(seed=9), Controller()
        ctrl.set_mode(mode)  # type: ignore[arg-type]
        loop = ClosedLoop(stage, ctrl)
        ctrl.set_setpoint(Pose(2.0, 1.0, -350.0))
        loop.run(0.05, fused=fused)
        ctrl.set_setpoint(Pose(-3.0, 2.0, -500.0))
        r = loop.run(0.03, fused=fused)
        assert loop.output is not None
        finals.append((r, loop.output, ctrl.correction))
    (ra, oa, ca), (rb, ob, cb) = finals
    assert ra.t_s == rb.t_s
    for field in ("strain_um", "voltage_v", "sensor_pose", "true_pose", "true_l_um"):
        assert_allclose(getattr(ra, field), getattr(rb, field), rtol=1e-9, atol=1e-9)
    assert_allclose(oa.targets_um, ob.targets_um, atol=1e-9)
    assert oa.on_target_axes == ob.on_target_axes
    assert oa.saturated == ob.saturated
    assert_allclose(ca, cb, atol=1e-9)
