"""Linear kinematics (eq. 1–3, eq. 5): the paper's matrices, their symmetry, round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from numpy.testing import assert_allclose

from sim import paper
from sim.linear import (
    JACOBIAN_NAMES,
    LEVER_ARM_MM,
    LinearKinematics,
    hinge_increments_urad,
    named_jacobian,
)

CIRCULANT = {
    "eq1": paper.THETA_B_URAD_PER_UM,
    "eq2": paper.THETA_C_URAD_PER_UM,
    "eq4": paper.STIFFNESS_N_PER_M,
}
# Extensions inside and a little beyond the 0…15 µm free stroke of the Tokin stacks.
EXTENSIONS = arrays(np.float64, (3,), elements=st.floats(-5.0, 20.0))
# Poses around the quoted workspace (±14 µm, ±13 µm, −765…0 µrad), with margin.
POSES = st.tuples(st.floats(-30, 30), st.floats(-30, 30), st.floats(-1500, 200)).map(np.array)


def _rot(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s], [s, c]])


@pytest.mark.parametrize("name", list(CIRCULANT))
def test_paper_matrices_are_circulant(name: str) -> None:
    """Limb i+1 is limb i rotated by −120°, so each row is the previous one shifted right."""
    m = CIRCULANT[name]
    assert_allclose(m, np.roll(np.roll(m, 1, axis=0), 1, axis=1), rtol=0, atol=0)


@pytest.mark.parametrize("name", JACOBIAN_NAMES)
def test_named_jacobian_is_the_papers(name: str) -> None:
    expected = {
        "theoretical": paper.JACOBIAN_THEORETICAL,
        "experimental": paper.JACOBIAN_EXPERIMENTAL,
    }
    assert_allclose(LinearKinematics.named(name).jacobian, expected[name], rtol=0, atol=0)


def test_unknown_jacobian_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown jacobian"):
        named_jacobian("measured")  # type: ignore[arg-type]


@pytest.mark.parametrize("col", [0, 1])
def test_eq3_xy_columns_are_120_degree_rotations(col: int) -> None:
    """Column j+1 of eq. 3's x-y block is column j rotated by −120° (clockwise numbering).

    The entries are printed to 3–4 significant figures (e.g. −3.22): half a unit of the
    last printed digit, 0.005, bounds the rounding.
    """
    j = paper.JACOBIAN_THEORETICAL
    assert_allclose(_rot(-120.0) @ j[:2, col], j[:2, col + 1], atol=0.005)


def test_eq3_gamma_row_is_symmetric() -> None:
    row = paper.JACOBIAN_THEORETICAL[2]
    assert_allclose(row, row[0], rtol=0, atol=0)


def test_equal_drive_gives_pure_rotation_in_eq3() -> None:
    """Σ of each x-y row of eq. 3 vanishes to its rounding (3 entries × 0.005)."""
    pose = LinearKinematics.named("theoretical").forward([5.0, 5.0, 5.0])
    assert_allclose(pose[:2], 0.0, atol=5.0 * 3 * 0.005)
    assert_allclose(pose[2], 5.0 * 3 * -59.96)


def test_hinge_increments_sum_to_platform_rotation() -> None:
    """ΔθA + ΔθB + ΔθC = Δγ in every limb (eq. 1, 2, 3 and ΔθA = −Δl/d).

    Eq. 1–2 are printed as integers and J_γ to 0.01: the sum can be off by up to
    0.5 + 0.5 µrad/µm from rounding, and d = 3.497 mm by 0.0005 mm (0.04 µrad/µm).
    """
    for pzt in range(3):
        l_um = np.zeros(3)
        l_um[pzt] = 1.0
        ta, tb, tc = hinge_increments_urad(l_um)
        gamma = paper.JACOBIAN_THEORETICAL[2] @ l_um
        assert_allclose(ta + tb + tc, gamma, atol=1.05)


def test_theta_a_is_minus_extension_over_lever_arm() -> None:
    ta, _, _ = hinge_increments_urad([[LEVER_ARM_MM, 0.0, -LEVER_ARM_MM]])
    assert_allclose(ta, [[-1000.0, 0.0, 1000.0]])  # 3.497 µm / 3.497 mm = 1 mrad


@pytest.mark.parametrize("name", JACOBIAN_NAMES)
@settings(max_examples=60, deadline=None)
@given(l_um=EXTENSIONS)
def test_inverse_of_forward_is_identity(name: str, l_um: np.ndarray) -> None:
    kin = LinearKinematics.named(name)
    assert_allclose(kin.inverse(kin.forward(l_um)), l_um, atol=1e-9)


@pytest.mark.parametrize("name", JACOBIAN_NAMES)
@settings(max_examples=60, deadline=None)
@given(pose=POSES)
def test_forward_of_inverse_is_identity(name: str, pose: np.ndarray) -> None:
    kin = LinearKinematics.named(name)
    assert_allclose(kin.forward(kin.inverse(pose)), pose, atol=1e-9)


def test_maps_are_vectorised_over_leading_axes() -> None:
    kin = LinearKinematics.named("experimental")
    rng = np.random.default_rng(2)
    batch = rng.uniform(0.0, 10.0, (4, 5, 3))
    out = kin.forward(batch)
    assert out.shape == (4, 5, 3)
    assert_allclose(out[2, 3], paper.JACOBIAN_EXPERIMENTAL @ batch[2, 3])


@pytest.mark.parametrize(
    ("values", "match"),
    [([1.0, 2.0], "shape"), ([1.0, math.nan, 0.0], "finite"), ([math.inf, 0.0, 0.0], "finite")],
)
def test_bad_inputs_are_refused(values: list[float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        LinearKinematics.named("theoretical").forward(values)


@pytest.mark.parametrize(
    "matrix",
    [np.ones((3, 3)), np.eye(2), np.full((3, 3), math.nan)],
    ids=["singular", "2x2", "nan"],
)
def test_bad_jacobians_are_refused(matrix: np.ndarray) -> None:
    with pytest.raises(ValueError, match="jacobian"):
        LinearKinematics(matrix)
