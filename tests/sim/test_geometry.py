"""Exact 3RRR loop closure: it linearises to eq. 1–3 and its solvers invert each other."""

from __future__ import annotations

import math
from decimal import Decimal

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from numpy.testing import assert_allclose

from sim import paper
from sim.geometry import (
    DEFAULT_GEOMETRY,
    Geometry,
    forward,
    forward_many,
    hinge_angles,
    inverse,
    linearise,
    residuals_mm2,
)
from sim.types import Actuators, Pose

# Eq. 3 exactly as printed: the number of decimals sets each entry's rounding bound.
EQ3_PRINTED = [
    ["1.905", "-3.22", "1.315"],
    ["-2.618", "-0.341", "2.96"],
    ["-59.96", "-59.96", "-59.96"],
]
EXTENSIONS = arrays(np.float64, (3,), elements=st.floats(-2.0, 17.0))
J_LIN, DTB_LIN, DTC_LIN = linearise()


def _half_unit(printed: str) -> float:
    """Half a unit in the last printed digit: the largest rounding error of the entry."""
    exponent = Decimal(printed).as_tuple().exponent
    assert isinstance(exponent, int)
    return 0.5 * 10.0**exponent


def _rot(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s], [s, c]])


@pytest.mark.parametrize("row", range(3), ids=["x", "y", "gamma"])
def test_linearisation_reproduces_eq3_to_its_printed_digits(row: int) -> None:
    """Every entry of J agrees with eq. 3 within half a unit of its last printed digit."""
    tol = [_half_unit(p) for p in EQ3_PRINTED[row]]
    err = np.abs(J_LIN[row] - [float(p) for p in EQ3_PRINTED[row]])
    assert np.all(err <= tol), (J_LIN[row], err, tol)


@pytest.mark.parametrize("row", range(3))
@pytest.mark.parametrize(
    ("ours", "printed"),
    [(DTB_LIN, paper.THETA_B_URAD_PER_UM), (DTC_LIN, paper.THETA_C_URAD_PER_UM)],
    ids=["eq1", "eq2"],
)
def test_linearisation_reproduces_eq1_eq2(row: int, ours: np.ndarray, printed: np.ndarray) -> None:
    """Eq. 1–2 are printed as integers: ours must round to them (|err| < 0.5).

    The geometry of DESIGN.md in fact gets within 0.05 of every entry (e.g. 480.99, −254.98).
    """
    assert_allclose(np.round(ours[row]), printed[row], rtol=0, atol=0)
    assert_allclose(ours[row], printed[row], atol=0.05)


def test_finite_difference_jacobian_at_rest_is_the_linearisation() -> None:
    """Central differences of the exact forward (h = 0.01 µm) against linearise().

    The solve is accurate to ~1e-10 µm, so the quotient's rounding is ~1e-8; truncation
    (h²·f'''/6) is smaller still: 1e-6 relative is ample.
    """
    h = 0.01
    cols = []
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        cols.append((np.array(forward(e)) - np.array(forward(-e))) / (2 * h))
    assert_allclose(np.column_stack(cols), J_LIN, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("col", [0, 1])
def test_linearised_xy_columns_are_120_degree_rotations(col: int) -> None:
    assert_allclose(_rot(-120.0) @ J_LIN[:2, col], J_LIN[:2, col + 1], atol=1e-12)


@pytest.mark.parametrize("stroke_um", [1.0, 7.0, 10.0, 15.0])
def test_equal_drive_is_a_pure_rotation(stroke_um: float) -> None:
    pose = forward((stroke_um, stroke_um, stroke_um))
    assert_allclose([pose.x_um, pose.y_um], 0.0, atol=1e-9)
    assert pose.gamma_urad < 0


@settings(max_examples=80, deadline=None)
@given(l_um=EXTENSIONS)
def test_loop_closure_residual_after_a_solve(l_um: np.ndarray) -> None:
    """|C_i − B_i|² − L2² at the solution is at float floor (L2² ≈ 121 mm², eps·121 ≈ 3e-14)."""
    assert_allclose(residuals_mm2(l_um, forward(l_um)), 0.0, atol=1e-12)


@settings(max_examples=80, deadline=None)
@given(l_um=EXTENSIONS)
def test_inverse_of_forward_is_identity(l_um: np.ndarray) -> None:
    assert_allclose(np.array(inverse(forward(l_um))), l_um, atol=1e-8)


@settings(max_examples=80, deadline=None)
@given(l_um=EXTENSIONS)
def test_forward_of_inverse_is_identity(l_um: np.ndarray) -> None:
    """Over the workspace: poses are generated as images of extensions under eq. 3."""
    target = Pose(*(paper.JACOBIAN_THEORETICAL @ l_um))
    assert_allclose(np.array(forward(inverse(target))), np.array(target), atol=1e-8)


@settings(max_examples=60, deadline=None)
@given(l_um=EXTENSIONS)
def test_cyclic_drive_rotates_the_pose_by_120_degrees(l_um: np.ndarray) -> None:
    """Shifting the drive to the next limb turns the whole linkage by −120° about the centre."""
    a = forward(l_um)
    b = forward(np.roll(l_um, 1))
    assert_allclose(_rot(-120.0) @ [a.x_um, a.y_um], [b.x_um, b.y_um], atol=1e-8)
    assert_allclose(b.gamma_urad, a.gamma_urad, atol=1e-8)


@settings(max_examples=60, deadline=None)
@given(l_um=EXTENSIONS)
def test_hinge_rotations_sum_to_platform_rotation(l_um: np.ndarray) -> None:
    pose = forward(l_um)
    h = hinge_angles(l_um, pose)
    total = np.add(np.add(h.theta_a_urad, h.theta_b_urad), h.theta_c_urad)
    assert_allclose(total, pose.gamma_urad, atol=1e-6)
    assert_allclose(h.theta_a_urad, -1e3 * l_um / DEFAULT_GEOMETRY.lever_arm_mm, atol=1e-9)


def test_small_exact_hinge_rotations_follow_eq1_eq2() -> None:
    """At 0.01 µm the second-order terms are ~1e-4 of the first: eq. 1–2 to 0.05 (rounding)."""
    h_um = 0.01
    for pzt in range(3):
        l_um = np.zeros(3)
        l_um[pzt] = h_um
        angles = hinge_angles(l_um)
        assert_allclose(
            np.array(angles.theta_b_urad) / h_um, paper.THETA_B_URAD_PER_UM[:, pzt], atol=0.05
        )
        assert_allclose(
            np.array(angles.theta_c_urad) / h_um, paper.THETA_C_URAD_PER_UM[:, pzt], atol=0.05
        )


@settings(max_examples=80, deadline=None)
@given(l_um=arrays(np.float64, (3,), elements=st.floats(0.0, 10.0)))
def test_one_newton_step_suffices_over_the_stroke(l_um: np.ndarray) -> None:
    """The second-order start is within 0.3 nm, so a single step meets the tolerance."""
    one = forward(l_um, max_iter=1)
    assert_allclose(np.array(one), np.array(forward(l_um, tol_mm=1e-20, max_iter=12)), atol=1e-9)
    assert_allclose(forward_many(l_um[None], max_iter=1)[0], np.array(one), atol=1e-9)


def test_too_few_iterations_far_out_is_an_error() -> None:
    """Far outside the stroke the start is microns off: one step cannot converge."""
    with pytest.raises(ArithmeticError, match="did not converge"):
        forward((60.0, -50.0, 0.0), max_iter=1)
    with pytest.raises(ArithmeticError, match="did not converge"):
        forward_many([(60.0, -50.0, 0.0)], max_iter=1)


def test_forward_many_matches_the_scalar_solver() -> None:
    rng = np.random.default_rng(7)
    l_um = rng.uniform(-2.0, 17.0, (200, 3))
    expected = np.array([forward(row) for row in l_um])
    assert_allclose(forward_many(l_um), expected, atol=1e-9)


def test_forward_accepts_actuators_and_arrays_alike() -> None:
    a = forward(Actuators(1.0, 2.0, 3.0))
    assert_allclose(np.array(forward(np.array([1.0, 2.0, 3.0]))), np.array(a), atol=0)
    assert isinstance(a, Pose)


def test_forward_many_of_no_rows_is_empty() -> None:
    assert forward_many(np.empty((0, 3))).shape == (0, 3)


@pytest.mark.parametrize("bad", [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0)])
def test_non_finite_extensions_are_refused(bad: tuple[float, float, float]) -> None:
    with pytest.raises(ValueError, match="finite"):
        forward(bad)
    with pytest.raises(ValueError, match="finite"):
        forward_many([bad])


def test_forward_many_wants_rows_of_three() -> None:
    with pytest.raises(ValueError, match="shape"):
        forward_many(np.zeros((4, 2)))


def test_pose_beyond_the_linkage_reach_is_refused() -> None:
    with pytest.raises(ValueError, match="reach"):
        inverse(Pose(40_000.0, 0.0, 0.0))  # 40 mm: beyond L1 + L2


@pytest.mark.parametrize("field", ["c_radius_mm", "bc_length_mm", "ab_length_mm", "lever_arm_mm"])
def test_geometry_refuses_non_positive_lengths(field: str) -> None:
    with pytest.raises(ValueError, match=field):
        Geometry(**{field: 0.0})


def test_another_geometry_gets_its_own_solver_constants() -> None:
    """The per-geometry cache must not leak: a longer lever arm means less motion per µm."""
    longer = Geometry(lever_arm_mm=2 * DEFAULT_GEOMETRY.lever_arm_mm)
    assert_allclose(
        np.array(forward((0.2, 0.0, 0.0), longer)), np.array(forward((0.1, 0.0, 0.0))), rtol=1e-4
    )
    assert_allclose(
        residuals_mm2((1.0, 2.0, 3.0), forward((1.0, 2.0, 3.0), longer), longer), 0.0, atol=1e-12
    )
