"""The twin's model: batch maps equal their scalar references, state carries across
batches, the servo is identified from the plant, and bad rows are refused."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.kinematics import StageKinematics
from sim.models import QuadraticModel
from sim.twin.model import (
    PROBE_LAGS,
    NoiseModel,
    ProbeMap,
    ResidualMap,
    TwinModel,
    off_grid_factor,
)
from sim.twin.scenario import Recording, Scenario, run_scenario
from sim.twin.servo import PLANT_1KHZ, ServoModel, identify
from sim.workspace import DEFAULT_STROKE

POSES = st.tuples(st.floats(-15, 15), st.floats(-15, 15), st.floats(-800, 50))


@pytest.fixture(scope="module")
def recording() -> Recording:
    return run_scenario(Scenario(duration_s=8.0, seed=3, mode="closed"))


@settings(max_examples=60, deadline=None)
@given(poses=st.lists(POSES, min_size=1, max_size=20))
def test_batch_gaps_equal_the_probe_geometry(poses: list[tuple[float, float, float]]) -> None:
    kin = StageKinematics.default()
    got = ProbeMap(kin).gaps(np.array(poses))
    want = np.array([kin.probes.probes_from_pose(p) for p in poses])  # type: ignore[arg-type]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_batch_pose_is_the_applied_model() -> None:
    rng = np.random.default_rng(0)
    ext = rng.uniform(0, 10, size=(50, 3))
    quad = QuadraticModel(StageKinematics.default().jacobian, rng.normal(0, 2e-3, (3, 6)),
                          DEFAULT_STROKE)  # fmt: skip
    default = StageKinematics.default()
    for kin in (default, StageKinematics.from_model(quad, default.probes)):
        want = kin.exact.forward(ext)
        np.testing.assert_allclose(ProbeMap(kin).pose(ext), want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("order", [0, 1, 2, 3])
def test_residual_map_features_are_the_monomials(order: int) -> None:
    g = np.random.default_rng(1).uniform(0, 10, size=(7, 3))
    u = (g - 5.0) / 5.0
    terms = [t for d in range(1, order + 1)
             for t in itertools.combinations_with_replacement(range(3), d)]  # fmt: skip
    want = [np.ones(7)] + [np.prod(u[:, list(t)], axis=1) for t in terms]
    got = ResidualMap.zero(order).features(g)
    np.testing.assert_allclose(got, np.stack(want, 1), rtol=1e-14)


@settings(max_examples=25, deadline=None)
@given(cuts=st.lists(st.integers(1, 1999), max_size=6, unique=True))
def test_batches_carry_the_state(recording: Recording, cuts: list[int]) -> None:
    """However the rows are cut into batches, the residuals are those of one batch."""
    rows = recording.slice(1000, 3000)
    whole = TwinModel(StageKinematics.default()).step(
        rows.t_s, rows.targets_um, rows.gauges_um, rows.probes_um
    )
    model = TwinModel(StageKinematics.default())
    parts = []
    for a, b in itertools.pairwise([0, *sorted(cuts), len(rows)]):
        p = rows.slice(a, b)
        parts.append(model.step(p.t_s, p.targets_um, p.gauges_um, p.probes_um))
    for name in ("gauge_um", "probe_um", "pose", "gauge_var_um2", "probe_scale"):
        got = np.concatenate([getattr(r, name) for r in parts])
        np.testing.assert_allclose(got, getattr(whole, name), rtol=1e-10, atol=1e-13)  # rounding


def test_identify_recovers_known_taps() -> None:
    rng = np.random.default_rng(4)
    true = ServoModel(
        np.array([[0.6, 0.2, 0.05, 0.0], [0.5, 0.1, 0.0, 0.0], [0.4, 0.3, 0.1, 0.02]])
    )
    targets = np.cumsum(rng.normal(0, 0.5, size=(5000, 3)) * (rng.random((5000, 1)) < 0.05), 0)
    pred = true.predict(targets, true.history(targets[0]))
    gauges = pred.gauges_um + rng.normal(0, 1e-3, size=targets.shape)
    np.testing.assert_allclose(identify(targets, gauges, 4).lag, true.lag, atol=2e-3)


# a step response that is linear between its taps: read between them, it is exact
BROKEN_LINE = ServoModel(np.array([[1.0, 0.45, 0.1, 0.02], [0.8, 0.3, 0.05, 0.0],
                                   [1.0, 0.6, 0.2, 0.05]]), period_s=2e-3)  # fmt: skip


def _irregular_ticks(n: int, period_s: float, seed: int) -> np.ndarray:
    """Tick times of a loop on a loaded wall clock: mostly a period apart, one in 30 late
    by up to 3 periods and the next one soon after, to regain the grid."""
    rng = np.random.default_rng(seed)
    dt = np.full(n, period_s)
    late = np.flatnonzero(rng.random(n - 1) < 1 / 30)
    dt[late] += rng.uniform(0.5, 3.0, late.size) * period_s
    dt[late + 1] = rng.uniform(0.2, 0.9, late.size) * period_s
    return np.cumsum(dt)


def _steps(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(0, 2.0, size=(n, 3)) * (rng.random((n, 1)) < 0.05), 0)


def test_late_ticks_are_judged_by_the_time_since_each_change() -> None:
    """Gauges read at irregular times from a servo running on its own clock: the model
    that counts a change's age in periods predicts them exactly, one counting ticks
    misses by a large part of each move; and the taps are identified from such rows."""
    t = _irregular_ticks(6000, 2e-3, seed=8)
    targets = _steps(t.size, seed=9)
    start = BROKEN_LINE.history(targets[0], t[0] - 2e-3)
    truth = BROKEN_LINE.predict(targets, start, t)
    rows = np.arange(6000)
    by_ticks = BROKEN_LINE.predict(targets, BROKEN_LINE.history(targets[0], -2e-3), rows * 2e-3)
    by_time = BROKEN_LINE.predict(targets, start, t)
    late = np.flatnonzero(np.diff(t) > 3e-3) + 1  # the rows after a late tick
    moved = np.abs(np.diff(targets, axis=0, prepend=targets[:1])).max(axis=1)
    assert np.abs(by_ticks.gauges_um - truth.gauges_um)[late].max() > 0.2 * moved.max()
    np.testing.assert_allclose(by_time.gauges_um, truth.gauges_um, atol=1e-12)
    gauges = truth.gauges_um + np.random.default_rng(10).normal(0, 1e-3, targets.shape)
    got = identify(targets, gauges, 4, skip=8, t_s=t)
    assert got.period_s == pytest.approx(2e-3)
    np.testing.assert_allclose(got.lag, BROKEN_LINE.lag, atol=2e-3)
    counted = identify(targets, gauges, 4, skip=8)  # as if a period apart: blurred taps
    miss = np.abs(got.lag - BROKEN_LINE.lag).max()
    assert np.abs(counted.lag - BROKEN_LINE.lag).max() > 3 * miss


def test_on_a_regular_grid_the_age_is_the_tap() -> None:
    """A period apart, reading between taps is the plain sum Σ_j c_j ΔT_{k−j}."""
    targets = _steps(500, seed=3)
    pred = BROKEN_LINE.predict(targets, BROKEN_LINE.history(targets[0]))
    pad = np.concatenate([np.repeat(targets[:1], 4, 0), targets])
    d = np.diff(pad, axis=0)
    want = targets - sum(BROKEN_LINE.lag[:, j] * d[4 - j - 1 : d.shape[0] - j] for j in range(4))
    np.testing.assert_allclose(pred.gauges_um, want, atol=1e-12)


def test_a_row_read_off_the_grid_while_moving_has_its_blur_widened(
    recording: Recording,
) -> None:
    """A tick 0.4 periods after the last, during a move: the probes' blur (the platform's
    lag behind the gauges, calibrated a period apart) is widened by its off-grid factor;
    the same shift at rest changes nothing (no blur to widen)."""
    rows = recording.slice(1000, 3000)
    kin = StageKinematics.default()
    nominal = NoiseModel.nominal(PLANT_1KHZ.taps)
    noise = dataclasses.replace(nominal, gauge_blur=np.full((3, PLANT_1KHZ.taps), 1e-4),
                                probe_blur=np.full(PROBE_LAGS, 2.0))  # fmt: skip
    even = TwinModel(kin, noise=noise).step(rows.t_s, rows.targets_um, rows.gauges_um,
                                           rows.probes_um)  # fmt: skip
    moving = int(np.argmax(even.probe_scale))
    resting = int(
        np.flatnonzero((even.probe_scale == 1.0) & (even.gauge_var_um2[:, 0] <= 4.1e-6))[50]
    )
    for k, rests in ((moving, False), (resting, True)):
        t = rows.t_s.copy()
        t[k] -= 0.6e-3  # 0.4 ms after the row before, 1.6 ms before the next
        odd = TwinModel(kin, noise=noise).step(t, rows.targets_um, rows.gauges_um,
                                               rows.probes_um)  # fmt: skip
        factor = float(off_grid_factor(np.array(0.4e-3), 1e-3))
        assert factor > 30.0  # 0.4 periods: a phase of the motion no calibrated row saw
        if rests:
            assert odd.probe_scale[k] == 1.0
        else:
            assert even.probe_scale[k] > 2.0
            want = 1.0 + factor * (even.probe_scale[k] - 1.0)
            assert odd.probe_scale[k] == pytest.approx(want, rel=1e-12)


def test_the_plants_servo_is_identified_again() -> None:
    """``PLANT_1KHZ`` came from one run; another seed and loop mode finds the same."""
    rec = run_scenario(Scenario(duration_s=20.0, seed=17, mode="closed"))
    got = identify(rec.targets_um, rec.gauges_um, PLANT_1KHZ.taps, skip=16)
    np.testing.assert_allclose(got.lag, PLANT_1KHZ.lag, atol=0.01)
    assert np.all(got.lag[:, 0] > 0.45)  # half of a change is followed within its tick


def test_residual_at_rest_is_the_readings_noise(recording: Recording) -> None:
    """Settled, the gauge residual is the gauge's 2 nm noise (the servo model is right)."""
    rows = recording.slice(1000, len(recording))
    res = TwinModel(StageKinematics.default()).step(rows.t_s, rows.targets_um, rows.gauges_um,
                                                    rows.probes_um)  # fmt: skip
    pred = PLANT_1KHZ.predict(rows.targets_um, PLANT_1KHZ.history(rows.targets_um[0]))
    rest = np.abs(pred.changes_um).max(axis=(1, 2)) < 1e-3
    assert rest.sum() > 1000
    assert np.std(res.gauge_um[rest], axis=0) == pytest.approx([0.002] * 3, rel=0.15)


@pytest.mark.parametrize(
    ("column", "value", "message"),
    [
        ("targets_um", np.nan, "finite"),
        ("probes_um", np.inf, "finite"),
        ("gauges_um", None, r"gauges_um must have shape \(5, 3\)"),
    ],
)
def test_bad_rows_are_refused(column: str, value: float | None, message: str) -> None:
    rows = {"targets_um": np.ones((5, 3)), "gauges_um": np.ones((5, 3)),
            "probes_um": np.full((5, 3), 500.0)}  # fmt: skip
    rows[column] = np.ones((4, 3)) if value is None else rows[column].copy()
    if value is not None:
        rows[column][2, 1] = value
    with pytest.raises(ValueError, match=message):
        TwinModel(StageKinematics.default()).step(np.arange(5) * 1e-3, **rows)


def test_a_servo_model_needs_three_rows_of_finite_taps() -> None:
    with pytest.raises(ValueError, match="3 x n taps"):
        ServoModel(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="finite"):
        ServoModel(np.full((3, 4), np.nan))
    with pytest.raises(ValueError, match="period"):
        ServoModel(np.zeros((3, 4)), period_s=0.0)
