"""The drawing geometry: true at k = 1, rigid links at any k, clicks map back through k."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from sim import drawing
from sim.geometry import DEFAULT_GEOMETRY, forward, hinge_angles
from sim.types import Pose

G = DEFAULT_GEOMETRY
# Poses inside the quoted workspace (±14 µm, ±13 µm, 0…−765 µrad).
POSES = [
    Pose(0.0, 0.0, 0.0),
    Pose(10.0, 0.0, 0.0),
    Pose(-14.0, 13.0, -765.0),
    Pose(3.0, -7.5, -300.0),
]
FACTORS = [1.0, 10.0, 300.0, 1000.0]


def _lengths(d: drawing.StageDrawing) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ab = np.linalg.norm(d.b_mm - d.a_mm, axis=1)
    bc = np.linalg.norm(d.c_mm - d.b_mm, axis=1)
    lever = np.linalg.norm(d.contact_mm - d.a_mm, axis=1)
    return ab, bc, lever


def test_rest_drawing_is_the_rest_geometry() -> None:
    d = drawing.draw(Pose(0.0, 0.0, 0.0), drawing.EXAGGERATION_DEFAULT)
    assert_allclose(d.a_mm, [lb.a_mm for lb in G.limbs], atol=1e-12)
    assert_allclose(d.b_mm, [lb.b_mm for lb in G.limbs], atol=1e-9)
    assert_allclose(d.c_mm, [lb.c_mm for lb in G.limbs], atol=1e-12)
    assert_allclose(d.hinge_drawn_urad, 0.0, atol=1e-6)
    # The stacks stand square to the lever's short arm, PZT_LENGTH_MM long.
    stack = np.linalg.norm(d.contact_mm - d.pzt_base_mm, axis=1)
    assert_allclose(stack, drawing.PZT_LENGTH_MM, rtol=1e-12)


@pytest.mark.parametrize("pose", POSES)
def test_k1_is_the_true_geometry(pose: Pose) -> None:
    """At k = 1 the drawn linkage is the exact kinematics: its lever angles drive the
    forward kinematics back to the pose, and its hinge angles are the exact ones."""
    d = drawing.draw(pose, 1.0)
    assert d.exaggeration == 1.0
    l_um = -d.hinge_drawn_urad[:, 0] * G.lever_arm_mm * 1e-3  # ΔθA = −Δl/d
    assert_allclose(forward(l_um), pose, atol=1e-9)
    exact = hinge_angles(l_um, pose)
    assert_allclose(d.hinge_drawn_urad[:, 1], exact.theta_b_urad, atol=1e-9)
    assert_allclose(d.hinge_drawn_urad[:, 2], exact.theta_c_urad, atol=1e-9)
    assert_allclose(d.centre_mm, [pose.x_um * 1e-3, pose.y_um * 1e-3], atol=1e-15)
    assert_allclose(d.hinge_true_urad, d.hinge_drawn_urad, atol=1e-9)


@pytest.mark.parametrize("k", FACTORS)
@pytest.mark.parametrize("pose", POSES)
def test_links_keep_their_lengths_and_meet_the_platform(pose: Pose, k: float) -> None:
    d = drawing.draw(pose, k)
    ab, bc, lever = _lengths(d)
    assert_allclose(ab, G.ab_length_mm, rtol=1e-12)
    assert_allclose(bc, G.bc_length_mm, rtol=1e-9)
    assert_allclose(lever, G.lever_arm_mm, rtol=1e-12)
    # The platform is a rigid triangle: the C joints keep their mutual distances.
    corners = drawing.platform_corners_mm()
    for i, j in ((0, 1), (1, 2), (2, 0)):
        assert math.isclose(
            float(np.linalg.norm(d.c_mm[i] - d.c_mm[j])),
            float(np.linalg.norm(corners[i] - corners[j])),
            rel_tol=1e-12,
        )
    # Base hinges and PZT stack bases never move.
    assert_allclose(d.a_mm, [lb.a_mm for lb in G.limbs], atol=1e-12)
    rest = drawing.draw(Pose(0.0, 0.0, 0.0), k)
    assert_allclose(d.pzt_base_mm, rest.pzt_base_mm, atol=1e-12)


@pytest.mark.parametrize("pose", POSES[1:])
def test_hinge_angles_are_k_times_true_to_first_order(pose: Pose) -> None:
    """The drawing bends like the stage: drawn hinge rotations ≈ k·true, with an error
    second order in the drawn angle (k = 10 keeps k·θ near 0.03 rad)."""
    k = 10.0
    d = drawing.draw(pose, k)
    drawn, true = d.hinge_drawn_urad, d.hinge_true_urad
    scale = np.abs(k * true).max()
    assert_allclose(drawn, k * true, atol=0.05 * scale)
    assert not np.allclose(drawn, k * true, atol=1e-6 * scale)  # it is not linear scaling
    assert_allclose(drawn.sum(axis=1), k * pose.gamma_urad, atol=1e-6 * max(scale, 1.0))


def test_the_platform_moves_k_times_the_pose() -> None:
    pose = Pose(10.0, -5.0, -200.0)
    d = drawing.draw(pose, drawing.EXAGGERATION_DEFAULT)
    k = drawing.EXAGGERATION_DEFAULT
    assert_allclose(d.centre_mm, [k * 10.0e-3, -k * 5.0e-3], rtol=1e-12)
    assert math.isclose(d.gamma_rad, -k * 200.0e-6, rel_tol=1e-12)
    # A 10 µm move at the default factor shifts the platform by 3 mm: clearly visible.
    moved = drawing.draw(Pose(10.0, 0.0, 0.0), k)
    assert float(np.linalg.norm(moved.c_mm[0] - drawing.draw(Pose(0, 0, 0), k).c_mm[0])) > 2.5


def test_factor_beyond_the_linkage_reach_is_lowered() -> None:
    pose = Pose(10.0, 0.0, 0.0)
    d = drawing.draw(pose, drawing.EXAGGERATION_MAX)
    assert 1.0 < d.exaggeration < drawing.EXAGGERATION_MAX
    ab, bc, _ = _lengths(d)
    assert_allclose(ab, G.ab_length_mm, rtol=1e-12)
    assert_allclose(bc, G.bc_length_mm, rtol=1e-9)
    # Just beyond the factor drawn, the linkage no longer closes.
    assert drawing.reachable_factor(pose, d.exaggeration * 1.001) < d.exaggeration * 1.001


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_bad_factor_is_refused(bad: float) -> None:
    with pytest.raises(ValueError, match="exaggeration"):
        drawing.draw(Pose(0.0, 0.0, 0.0), bad)
    with pytest.raises(ValueError, match="exaggeration"):
        drawing.click_to_pose((1.0, 1.0), bad, 0.0)


def test_platform_transform_is_a_rotation_about_z() -> None:
    pos, wxyz = drawing.platform_transform(Pose(2.0, 3.0, -500.0), 100.0)
    assert_allclose(pos, [0.2, 0.3], rtol=1e-12)
    assert_allclose(np.linalg.norm(wxyz), 1.0, rtol=1e-12)
    assert_allclose(2.0 * math.atan2(wxyz[3], wxyz[0]), -0.05, rtol=1e-12)
    assert_allclose(wxyz[1:3], 0.0)


def test_outline_is_closed_and_scaled() -> None:
    square_um = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    segs = drawing.outline_mm(square_um, 300.0)
    assert segs.shape == (4, 2, 2)
    assert_allclose(segs[:, 1], np.roll(segs[:, 0], -1, axis=0))
    assert_allclose(segs[2, 0], [3.0, 3.0])
    assert drawing.outline_mm(np.empty((0, 2)), 300.0).shape == (0, 2, 2)


def test_ray_meets_the_base_plane() -> None:
    assert drawing.ray_to_plane_mm((0, 0, 100), (0.1, -0.2, -1.0), 0.0) == pytest.approx(
        (10.0, -20.0)
    )
    assert drawing.ray_to_plane_mm((0, 0, 100), (1.0, 0.0, 0.0)) is None  # parallel
    assert drawing.ray_to_plane_mm((0, 0, 100), (0.0, 0.0, 1.0)) is None  # looking away


finite = st.floats(-20.0, 20.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    x=finite,
    y=finite,
    gamma=st.floats(-800.0, 100.0, allow_nan=False),
    k=st.floats(drawing.EXAGGERATION_MIN, drawing.EXAGGERATION_MAX),
    cam=st.tuples(finite, finite, st.floats(20.0, 200.0)),
)
def test_click_round_trip(x: float, y: float, gamma: float, k: float, cam: tuple) -> None:
    """A pose drawn at k, clicked at its drawn centre from any camera, comes back."""
    pose = Pose(x, y, gamma)
    centre, _ = drawing.platform_transform(pose, k)
    origin = np.array(cam)
    direction = np.array([centre[0], centre[1], 0.0]) - origin
    hit = drawing.ray_to_plane_mm(origin, direction / np.linalg.norm(direction), 0.0)
    assert hit is not None
    back = drawing.click_to_pose(hit, k, gamma)
    assert_allclose(back, pose, atol=1e-9 * max(1.0, k))


def test_colours() -> None:
    assert drawing.extension_rgb(0.0, (0.0, 10.0)) == (40, 60, 160)
    assert drawing.extension_rgb(10.0, (0.0, 10.0)) == (220, 30, 30)
    assert drawing.extension_rgb(99.0, (0.0, 10.0)) == drawing.extension_rgb(10.0, (0.0, 10.0))
    assert drawing.diverging_rgb(0.0, 1500.0) == (215, 215, 215)
    hot, cold = drawing.diverging_rgb(1500.0, 1500.0), drawing.diverging_rgb(-1500.0, 1500.0)
    assert hot[0] > hot[2]
    assert cold[2] > cold[0]
