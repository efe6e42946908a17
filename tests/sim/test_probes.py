"""The eddy-current probe model: exact gaps, their inverse, the noise it is sized to."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from sim.probes import ProbeErrors, ProbeGeometry
from sim.types import Pose

GEOM = ProbeGeometry()
poses = st.builds(
    Pose,
    st.floats(-20, 20),
    st.floats(-20, 20),
    st.floats(-900, 100),
)


@given(poses)
def test_pose_round_trips_through_the_exact_gaps(pose: Pose) -> None:
    back = GEOM.pose_from_probes(GEOM.probes_from_pose(pose))
    assert_allclose(back, pose, atol=1e-9)


def test_linear_map_matches_finite_differences_of_the_exact_gaps() -> None:
    h = 1e-3
    rest = np.asarray(GEOM.probes_from_pose(Pose(0, 0, 0)))
    cols = [
        (np.asarray(GEOM.probes_from_pose(Pose(*(h * np.eye(3)[k])))) - rest) / h for k in range(3)
    ]
    assert_allclose(np.column_stack(cols), GEOM.linear_map(), atol=1e-7)


def test_rest_pose_reads_the_stand_offs() -> None:
    assert_allclose(GEOM.probes_from_pose(Pose(0, 0, 0)), GEOM.gaps_um)


def test_rotation_is_second_order_visible_beyond_the_linear_map() -> None:
    """At -765 µrad the rotated target planes shift the gaps by nm: why the inverse is exact."""
    pose = Pose(14.0, 13.0, -765.0)
    linear = np.asarray(GEOM.gaps_um) + GEOM.linear_map() @ np.asarray(pose)
    assert np.max(np.abs(np.asarray(GEOM.probes_from_pose(pose)) - linear)) > 1e-3


def test_default_noise_gives_the_pose_noise_table_iii_needs() -> None:
    rng = np.random.default_rng(7)
    errors = ProbeErrors()
    pose = Pose(5.0, -3.0, -400.0)
    est = np.array([GEOM.pose_from_probes(errors.read(GEOM, pose, rng)) for _ in range(4000)])
    sd = (est - np.asarray(pose)).std(axis=0)
    assert_allclose(sd, (0.025, 0.012, 0.14), rtol=0.08)


def test_scale_and_offset_errors_bias_the_pose() -> None:
    rng = np.random.default_rng(0)
    quiet = ProbeErrors(noise_um=(0, 0, 0), common_noise_um=0.0)
    biased = ProbeErrors(
        noise_um=(0, 0, 0),
        common_noise_um=0.0,
        scale_error=(0.01, 0, 0),
        offset_um=(0.0, 0.05, -0.05),
    )
    pose = Pose(10.0, 0.0, 0.0)
    clean = GEOM.pose_from_probes(quiet.read(GEOM, pose, rng))
    seen = GEOM.pose_from_probes(biased.read(GEOM, pose, rng))
    assert_allclose(clean, pose, atol=1e-9)
    assert seen.x_um == pytest.approx(10.1)
    assert seen.gamma_urad == pytest.approx(2.5)  # (0.05 + 0.05) / (2 * 0.02 µm/µrad)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"normals": ((1.0, 0.0), (0.0, 1.0), (0.0, 2.0))}, "unit vector"),
        ({"points_mm": ((20.0, 0.0), (20.0, 0.0), (20.0, 0.0))}, "cannot resolve"),
        ({"gaps_um": (500.0, float("nan"), 500.0)}, "finite"),
    ],
)
def test_bad_geometry_is_refused(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ProbeGeometry(**kwargs)  # type: ignore[arg-type]


def test_non_finite_readings_are_refused() -> None:
    with pytest.raises(ValueError, match="finite"):
        GEOM.pose_from_probes((500.0, float("nan"), 500.0))


# --- the compiled probe model (the server's per-tick path) against this reference ---
ERRORS = ProbeErrors(scale_error=(0.01, -0.02, 0.003), offset_um=(0.1, -0.2, 0.3))
normals = st.lists(st.floats(-5, 5), min_size=4, max_size=4)


@given(poses, normals)
def test_the_compiled_probe_model_equals_the_python_one_to_the_bit(
    pose: Pose, z: list[float]
) -> None:
    from sim.plant import bind

    kernel = bind()  # registers the compiled path that GEOM.pose_into takes below
    v = np.zeros(15)
    v[0:3] = pose
    kernel.probe_gaps(GEOM.packed, v, 0, 3)
    assert tuple(v[3:6].tolist()) == GEOM.probes_from_pose(pose)
    assert kernel.probe_pose(GEOM.packed, v, 3, 6) == 0
    assert tuple(v[6:9].tolist()) == GEOM.pose_from_probes(GEOM.probes_from_pose(pose))
    packed = np.concatenate([GEOM.packed, ERRORS.packed])
    kernel.probe_read(packed, np.array(z), 0, v, 0, 9)
    assert tuple(v[9:12].tolist()) == ERRORS.read_z(GEOM, pose, z)
    GEOM.pose_into(v, 9, 12)  # the registered compiled path, through the geometry
    assert tuple(v[12:15].tolist()) == GEOM.pose_from_probes(ERRORS.read_z(GEOM, pose, z))


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_pose_into_refuses_a_non_finite_gap_and_writes_nothing(
    bad: float, compiled: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    import sim.probes
    from sim.plant import bind

    assert sim.probes.compiled_pose is bind().probe_pose  # binding registers the compiled path
    if not compiled:  # a hardware stage process, which never loads the simulator
        monkeypatch.setattr(sim.probes, "compiled_pose", None)
    good = np.array([501.0, 499.0, 500.5, 0.0, 0.0, 0.0])
    GEOM.pose_into(good, 0, 3)
    assert tuple(good[3:].tolist()) == GEOM.pose_from_probes((501.0, 499.0, 500.5))
    v = np.array([500.0, bad, 500.0, 7.0, 8.0, 9.0])
    with pytest.raises(ValueError, match="finite"):
        GEOM.pose_into(v, 0, 3)
    assert v[3:].tolist() == [7.0, 8.0, 9.0]


def test_read_draws_the_four_normals_read_z_takes() -> None:
    pose = Pose(3.0, -2.0, -400.0)
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    assert ERRORS.read(GEOM, pose, a) == ERRORS.read_z(GEOM, pose, b.standard_normal(4).tolist())
