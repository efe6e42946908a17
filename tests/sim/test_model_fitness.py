"""A calibration is judged by what it would do over the stroke before it is applied: eq. 5 and
honest refinements pass; models that cannot control the stage are refused, naming where."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.kinematics import StageKinematics
from sim.model_fitness import box_points, judge, mismatch_eigenvalues
from sim.models import LinearModel, QuadraticModel
from sim.workspace import DEFAULT_STROKE, StrokeRange

J5 = StageKinematics.default().jacobian
MISMATCH = 0.5  # ControllerConfig.mismatch_ratio's default


def test_eq5_itself_and_a_few_percent_off_are_fit() -> None:
    assert judge(LinearModel(J5), DEFAULT_STROKE, J5, MISMATCH) is None
    assert judge(LinearModel(J5 * 1.05), DEFAULT_STROKE, J5, MISMATCH) is None


def test_the_grid_spans_the_box_corners_included() -> None:
    pts = box_points(StrokeRange(0.0, 10.0))
    assert len(pts) == 27
    assert {tuple(p) for p in pts} >= {(0.0, 0.0, 0.0), (10.0, 10.0, 10.0), (0.0, 10.0, 0.0)}


@pytest.mark.parametrize(
    ("scale", "gain"),
    [(1e300, 1e-300), (0.1, 10.0), (3.0, 1 / 3)],
)
def test_a_model_of_another_size_is_refused_with_the_gain_it_would_have(
    scale: float, gain: float
) -> None:
    with np.errstate(all="ignore"):
        unfit = judge(LinearModel(J5 * scale), DEFAULT_STROKE, J5, MISMATCH)
    assert unfit is not None
    assert f"gain of {gain:.3g}" in unfit.reason


@pytest.mark.parametrize("row", [0, 1, 2])
def test_a_sign_flipped_row_is_refused(row: int) -> None:
    flipped = J5.copy()
    flipped[row] *= -1
    unfit = judge(LinearModel(flipped), DEFAULT_STROKE, J5, MISMATCH)
    assert unfit is not None
    assert "gain of -1" in unfit.reason
    assert "would not converge" in unfit.describe()


def test_a_quadratic_fitted_on_a_tiny_box_is_refused_over_the_stroke() -> None:
    rng = np.random.default_rng(3)
    tiny = QuadraticModel(J5, rng.normal(0.0, 0.5, (3, 6)), StrokeRange(0.0, 0.01))
    assert judge(tiny, StrokeRange(0.0, 0.01), J5, MISMATCH) is None  # fine where it was fitted
    unfit = judge(tiny, DEFAULT_STROKE, J5, MISMATCH)
    assert unfit is not None
    assert max(unfit.l_um) > 0.01  # the worst point lies outside the fitted box


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-0.3, 0.3), min_size=9, max_size=9))
def test_the_verdict_is_the_eigenvalue_bound_for_any_linear_model(d: list[float]) -> None:
    """Linear: M is the same everywhere, so fit exactly when all |λ(J5 J⁻¹) − 1| ≤ 0.5."""
    jac = J5 @ (np.eye(3) + np.reshape(d, (3, 3)))
    eig = mismatch_eigenvalues(J5, jac)
    fit = bool(np.max(np.abs(eig - 1.0)) <= MISMATCH)
    assert (judge(LinearModel(jac), DEFAULT_STROKE, J5, MISMATCH) is None) == fit


def test_the_mismatch_must_be_a_fraction() -> None:
    with pytest.raises(ValueError, match="0 < mismatch < 1"):
        judge(LinearModel(J5), DEFAULT_STROKE, J5, 1.0)
