"""Kinematic models: the linear one is eq. 5's LinearKinematics, the quadratic one inverts
exactly over its box, refuses a model that folds, and both survive a JSON round trip."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from sim import paper
from sim.linear import LinearKinematics
from sim.models import (
    MODEL_VERSION,
    LinearModel,
    QuadraticModel,
    check,
    feed_forward,
    model_from_dict,
)
from sim.types import Pose
from sim.workspace import StrokeRange
from sim.workspace import check as linear_check

BOX = StrokeRange(0.0, 10.0)
EQ5 = paper.JACOBIAN_EXPERIMENTAL
# A quadratic part of the size the simulated stage shows (~2 % of J·l at full stroke).
C = np.array(
    [
        [2.0e-3, -1.0e-3, 0.5e-3, -1.5e-3, 0.8e-3, 1.2e-3],
        [-1.2e-3, 0.7e-3, -0.4e-3, 1.8e-3, -0.9e-3, 1.0e-3],
        [0.09, 0.03, 0.03, -0.07, 0.03, 0.08],
    ]
)
QUAD = QuadraticModel(EQ5, C, BOX)
extensions = st.lists(st.floats(0.0, 10.0, allow_nan=False), min_size=3, max_size=3).map(np.array)


def test_linear_model_is_the_linear_kinematics_of_eq5() -> None:
    lin, ref = LinearModel(EQ5), LinearKinematics(EQ5)
    l_um = np.random.default_rng(0).uniform(0, 10, (20, 3))
    assert isinstance(lin, LinearKinematics)
    assert_allclose(lin.forward(l_um), ref.forward(l_um), rtol=0, atol=0)
    assert_allclose(lin.inverse(ref.forward(l_um)), ref.inverse(ref.forward(l_um)), atol=0)
    assert_allclose(lin.jacobian_at(l_um[:2]), np.stack([EQ5, EQ5]))


def test_quadratic_forward_is_linear_plus_the_products() -> None:
    l_um = np.array([1.0, 2.0, 3.0])
    prods = np.array([1.0, 2.0, 3.0, 4.0, 6.0, 9.0])  # l1², l1l2, l1l3, l2², l2l3, l3²
    assert_allclose(QUAD.forward(l_um), EQ5 @ l_um + C @ prods)
    assert_allclose(QuadraticModel(EQ5, np.zeros((3, 6)), BOX).forward(l_um), EQ5 @ l_um)


def test_quadratic_jacobian_matches_finite_differences() -> None:
    l_um, h = np.array([3.0, 7.0, 1.5]), 1e-4
    fd = np.column_stack(
        [(QUAD.forward(l_um + h * e) - QUAD.forward(l_um - h * e)) / (2 * h) for e in np.eye(3)]
    )
    assert_allclose(QUAD.jacobian_at(l_um), fd, rtol=1e-8, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(extensions)
def test_quadratic_inverse_is_exact_over_the_box(l_um: np.ndarray) -> None:
    pose = QUAD.forward(l_um)
    back = QUAD.inverse(pose)
    assert_allclose(back, l_um, atol=1e-10)
    assert_allclose(QUAD.forward(back), pose, atol=1e-9)


def test_quadratic_inverse_is_vectorised_and_differs_from_the_linear_one() -> None:
    l_um = np.random.default_rng(1).uniform(0, 10, (500, 3))
    poses = QUAD.forward(l_um)
    assert_allclose(QUAD.inverse(poses), l_um, atol=1e-10)
    assert QUAD.inverse(poses.reshape(25, 20, 3)).shape == (25, 20, 3)
    # the quadratic part matters: eq. 5's inverse misses by ~0.1 µm somewhere
    assert np.abs(LinearModel(EQ5).inverse(poses) - l_um).max() > 0.05


def test_a_model_that_folds_over_its_box_is_refused() -> None:
    assert QUAD.fold() < 0.1
    with pytest.raises(ValueError, match="inverse would not be unique"):
        QuadraticModel(EQ5, 30 * C, BOX)
    # the same coefficients are fine over a small enough box
    assert QuadraticModel(EQ5, 30 * C, StrokeRange(0.0, 1.0)).fold() < 0.5


@pytest.mark.parametrize(
    ("linear", "quadratic", "message"),
    [
        (np.zeros((3, 3)), C, "singular"),
        (EQ5[:2], C, "linear must be"),
        (EQ5, C[:, :5], "quadratic must be"),
        (EQ5, np.full((3, 6), np.nan), "quadratic must be"),
    ],
)
def test_bad_quadratic_parameters_are_refused(
    linear: np.ndarray, quadratic: np.ndarray, message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        QuadraticModel(linear, quadratic, BOX)


def test_inverse_refuses_bad_poses_and_far_away_ones() -> None:
    with pytest.raises(ValueError, match="finite"):
        QUAD.inverse([np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 3\)"):
        QUAD.inverse([1.0, 2.0])
    with pytest.raises(ValueError, match="did not converge"):
        QUAD.inverse([1e9, -1e9, 1e12])


@pytest.mark.parametrize("model", [LinearModel(EQ5), QUAD])
def test_json_round_trip(model: LinearModel | QuadraticModel) -> None:
    d = json.loads(json.dumps(model.to_dict()))
    assert d["kind"] == model.kind
    assert d["version"] == MODEL_VERSION
    back = model_from_dict(d)
    assert type(back) is type(model)
    l_um = np.random.default_rng(2).uniform(0, 10, (10, 3))
    assert_allclose(back.forward(l_um), model.forward(l_um), rtol=0, atol=0)


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ([1, 2], "JSON object"),
        ({"kind": "linear", "version": 99, "jacobian": EQ5.tolist()}, "version 99"),
        ({"kind": "cubic", "version": MODEL_VERSION}, "unknown model kind 'cubic'"),
        ({"kind": "linear", "version": MODEL_VERSION}, "jacobian must be"),
        ({"kind": "linear", "version": MODEL_VERSION, "jacobian": [["a"] * 3] * 3}, "jacobian"),
        ({**QUAD.to_dict(), "terms": ["l1*l1"] * 6}, "terms must be"),
        ({**QUAD.to_dict(), "box_um": [5, 1]}, "max_um > min_um"),
    ],
)
def test_bad_documents_name_what_is_wrong(doc: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        model_from_dict(doc)


def test_reachability_through_the_linear_model_is_the_workspace_check() -> None:
    pose = Pose(13.0, 0.0, -100.0)
    ours, ref = check(LinearModel(EQ5), BOX, pose), linear_check(LinearKinematics(EQ5), BOX, pose)
    assert ours == ref
    assert not ours.reachable


def test_reachability_uses_the_exact_quadratic_inverse() -> None:
    # Extensions inside the box but within the quadratic part's reach of its top:
    # eq. 5's inverse puts PZT3 inside the stroke, the exact inverse just above it.
    l_um = np.array([8.0, 8.0, 10.05])
    pose = Pose(*QUAD.forward(l_um).tolist())
    assert LinearModel(EQ5).inverse(np.array(pose))[2] < 10.0
    r = check(QUAD, BOX, pose)
    assert r.pose == pose
    assert_allclose(r.l_um, l_um, atol=1e-9)
    assert r.limiting is not None
    assert (r.limiting.actuator, r.limiting.limit) == (3, "max")
    assert check(QUAD, BOX, Pose(*QUAD.forward([8.0, 8.0, 9.9]).tolist())).reachable


def test_reachability_of_a_pose_the_inverse_cannot_reach() -> None:
    r = check(QUAD, BOX, Pose(1e9, -1e9, 1e12))
    assert not r.reachable


def test_feed_forward_clips_to_the_stroke() -> None:
    poses = QUAD.forward(np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 12.0]]))
    t = feed_forward(QUAD, poses, BOX)
    assert_allclose(t[0], [1.0, 2.0, 3.0], atol=1e-10)
    assert t[1, 2] == 10.0


def test_scalar_inverse_matches_the_vectorised_one_cold_and_warm() -> None:
    l_um = np.random.default_rng(3).uniform(0, 10, (50, 3))
    poses = QUAD.forward(l_um)
    batch = QUAD.inverse(poses)
    for pose, ref in zip(poses, batch, strict=True):
        p = (float(pose[0]), float(pose[1]), float(pose[2]))
        assert_allclose(QUAD.inverse_point(p), ref, atol=1e-11)
        warm = (float(ref[0]) + 0.01, float(ref[1]) - 0.02, float(ref[2]) + 0.005)
        assert_allclose(QUAD.inverse_point(p, warm), ref, atol=1e-11)
    assert_allclose(QUAD.inverse(poses[0]), batch[0], atol=1e-11)  # one pose: scalar path


def test_scalar_inverse_refuses_bad_and_far_away_poses() -> None:
    with pytest.raises(ValueError, match="finite"):
        QUAD.inverse_point((np.inf, 0.0, 0.0))
    with pytest.raises(ValueError, match="did not converge"):
        QUAD.inverse_point((1e9, -1e9, 1e12))
