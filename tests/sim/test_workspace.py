"""Workspace of the constant-Jacobian stage: extremes, reachability, x-y sections."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from numpy.testing import assert_allclose

from sim import paper
from sim.linear import JACOBIAN_NAMES, JacobianName, LinearKinematics
from sim.types import Pose
from sim.workspace import StrokeRange, check, check_extensions, extremes, section_xy_um

STROKE = StrokeRange(0.0, 10.0)
EQ5 = LinearKinematics.named("experimental")
INSIDE = arrays(np.float64, (3,), elements=st.floats(0.0, 10.0))


def _pose(kin: LinearKinematics, l_um: np.ndarray | list[float]) -> Pose:
    return Pose(*kin.forward(np.asarray(l_um, dtype=np.float64)).tolist())


def _inside_convex(poly: np.ndarray, point: np.ndarray, tol: float) -> bool:
    """Point in a counter-clockwise convex polygon: left of (or on) every edge."""
    edges = np.roll(poly, -1, axis=0) - poly
    rel = point - poly
    cross = edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0]
    scale = np.linalg.norm(edges, axis=1)
    return bool(np.all(cross >= -tol * scale))


@pytest.mark.parametrize(
    ("dof", "quoted"),
    [
        ("x_um", paper.QUOTED_WORKSPACE_X_UM),
        ("y_um", paper.QUOTED_WORKSPACE_Y_UM),
    ],
)
def test_quoted_xy_workspace_matches_a_10um_stroke(dof: str, quoted: float) -> None:
    """Section 6's ±14, ±13 µm, quoted as integers: our largest excursion is within 1 µm."""
    lo, hi = getattr(extremes(EQ5, STROKE), dof)
    assert abs(max(-lo, hi) - quoted) < 1.0
    assert lo < 0 < hi


def test_quoted_gamma_matches_a_10um_stroke_not_7um() -> None:
    """−765 µrad (an integer: ±0.5) comes out at 0…10 µm; the stated 0…7 µm gives −535."""
    g10 = extremes(EQ5, STROKE).gamma_urad
    g7 = extremes(EQ5, StrokeRange(*paper.QUOTED_WORKSPACE_STROKE_UM)).gamma_urad
    assert_allclose(g10, (paper.QUOTED_WORKSPACE_GAMMA_URAD, 0.0), atol=0.5)
    assert g7[0] > paper.QUOTED_WORKSPACE_GAMMA_URAD + 200.0


@pytest.mark.parametrize("name", JACOBIAN_NAMES)
@settings(max_examples=50, deadline=None)
@given(l_um=INSIDE)
def test_every_image_of_the_box_lies_within_the_extremes(
    name: JacobianName, l_um: np.ndarray
) -> None:
    kin = LinearKinematics.named(name)
    ext = extremes(kin, STROKE)
    pose = kin.forward(l_um)
    for value, (lo, hi) in zip(pose, (ext.x_um, ext.y_um, ext.gamma_urad), strict=True):
        assert lo - 1e-9 <= value <= hi + 1e-9


@pytest.mark.parametrize("name", JACOBIAN_NAMES)
def test_extremes_are_attained_at_corners(name: JacobianName) -> None:
    kin = LinearKinematics.named(name)
    ext = extremes(kin, STROKE)
    images = kin.forward(STROKE.corners_um())
    for k, (lo, hi) in enumerate((ext.x_um, ext.y_um, ext.gamma_urad)):
        assert_allclose([images[:, k].min(), images[:, k].max()], [lo, hi])


@pytest.mark.parametrize(
    ("l_um", "actuator", "limit"),
    [
        ([5.0, 12.0, 5.0], 2, "max"),
        ([-1.5, 5.0, 5.0], 1, "min"),
        ([5.0, 5.0, 10.25], 3, "max"),
    ],
)
def test_reachability_names_the_actuator_and_limit(
    l_um: list[float], actuator: int, limit: str
) -> None:
    result = check(EQ5, STROKE, _pose(EQ5, l_um))
    assert not result.reachable
    worst = result.limiting
    assert worst is not None
    assert (worst.actuator, worst.limit) == (actuator, limit)
    expected_excess = max(l_um[actuator - 1] - 10.0, 0.0 - l_um[actuator - 1])
    assert_allclose(worst.excess_um, expected_excess, atol=1e-9)
    text = worst.describe()
    assert f"PZT{actuator}" in text
    assert limit in text


def test_reachability_reports_every_violation_and_the_worst() -> None:
    result = check(EQ5, STROKE, _pose(EQ5, [-0.5, 13.0, 11.0]))
    assert {(v.actuator, v.limit) for v in result.violations} == {
        (1, "min"),
        (2, "max"),
        (3, "max"),
    }
    assert result.limiting is not None
    assert result.limiting.actuator == 2


def test_extensions_are_checked_against_the_stroke_as_given() -> None:
    """A model's dry run hands its own inverse's extensions over: the same verdicts as
    the linear check's, the tolerance honoured, a non-finite extension refused."""
    pose = Pose(1.0, 2.0, -300.0)
    r = check_extensions(STROKE, pose, [10.0 + 5e-10, -0.2, 4.0])
    assert r.pose == pose
    assert r.l_um == (10.0 + 5e-10, -0.2, 4.0)
    assert [(v.actuator, v.limit) for v in r.violations] == [(2, "min")]
    assert check_extensions(STROKE, pose, np.array([0.0, 10.0, 5.0])).reachable
    with pytest.raises(ValueError, match="finite"):
        check_extensions(STROKE, pose, [1.0, math.nan, 2.0])


@settings(max_examples=50, deadline=None)
@given(l_um=INSIDE)
def test_poses_from_the_box_are_reachable(l_um: np.ndarray) -> None:
    result = check(EQ5, STROKE, _pose(EQ5, l_um))
    assert result.reachable
    assert result.limiting is None
    assert_allclose(result.l_um, l_um, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(l_um=INSIDE)
def test_section_contains_reachable_points(l_um: np.ndarray) -> None:
    pose = EQ5.forward(l_um)
    g_lo, g_hi = extremes(EQ5, STROKE).gamma_urad
    # At the γ extremes the section shrinks to a vertex, which has no polygon.
    assume(g_lo + 1e-6 < pose[2] < g_hi - 1e-6)
    poly = section_xy_um(EQ5, STROKE, float(pose[2]))
    assert len(poly) >= 3
    assert _inside_convex(poly, pose[:2], tol=1e-7)


@settings(max_examples=60, deadline=None)
@given(
    l_um=INSIDE,
    pzt=st.integers(0, 2),
    excess_um=st.floats(0.05, 5.0),
    above=st.booleans(),
)
def test_section_excludes_unreachable_points(
    l_um: np.ndarray, pzt: int, excess_um: float, above: bool
) -> None:
    """Push one PZT beyond its stroke: the pose (J is bijective) cannot be reached."""
    l_out = l_um.copy()
    l_out[pzt] = 10.0 + excess_um if above else -excess_um
    pose = EQ5.forward(l_out)
    poly = section_xy_um(EQ5, STROKE, float(pose[2]))
    assert len(poly) == 0 or not _inside_convex(poly, pose[:2], tol=1e-7)


@pytest.mark.parametrize("gamma_urad", [10.0, -800.0])
def test_section_outside_the_gamma_range_is_empty(gamma_urad: float) -> None:
    assert section_xy_um(EQ5, STROKE, gamma_urad).shape == (0, 2)


def test_section_polygon_is_counter_clockwise() -> None:
    poly = section_xy_um(EQ5, STROKE, -380.0)
    x, y = poly[:, 0], poly[:, 1]
    signed_area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    assert signed_area > 0
    assert 3 <= len(poly) <= 6


@pytest.mark.parametrize(("lo", "hi"), [(0.0, 0.0), (5.0, 1.0), (math.nan, 10.0), (0.0, math.inf)])
def test_stroke_range_refuses_bad_bounds(lo: float, hi: float) -> None:
    with pytest.raises(ValueError, match=r"stroke|max_um"):
        StrokeRange(lo, hi)


def test_section_refuses_non_finite_gamma() -> None:
    with pytest.raises(ValueError, match="finite"):
        section_xy_um(EQ5, STROKE, math.nan)
