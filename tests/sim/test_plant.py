"""Physics of the simulated stage: statics, dynamics, hysteresis, noise."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from sim import paper
from sim.plant import PlantParams, SimulatedStage
from sim.plant.mechanics import dc_tip_per_free, modal_frequencies_hz


@pytest.fixture(scope="module")
def stage() -> SimulatedStage:
    return SimulatedStage(seed=3)


def _hold(stage: SimulatedStage, targets: list[float], t_s: float = 0.2) -> None:
    stage.reset()
    stage.advance(targets, t_s)


def test_loaded_stroke_is_free_stroke_times_stiffness_ratio(stage: SimulatedStage) -> None:
    p = stage.params
    kp, kb = p.stack_stiffness_n_per_um, p.base_stiffness_n_per_um
    k4 = p.stiffness_n_per_m / 1e6
    # Static balance: stack spring against the base spring in series with eq. 4.
    k_load = np.linalg.inv(np.linalg.inv(k4) + np.eye(3) / kb)
    expected = np.linalg.solve(kp * np.eye(3) + k_load, kp * np.eye(3))
    assert_allclose(dc_tip_per_free(stage.mechanism), expected, rtol=1e-10)
    # The loaded stroke must cover the 0…10 µm commandable range with headroom.
    loaded_um = p.free_stroke_um * expected.sum(axis=1)
    assert np.all(loaded_um > 1.1 * p.stroke.max_um)
    assert np.all(loaded_um < p.free_stroke_um)


def test_voltage_mode_static_extension_matches_dc_gain() -> None:
    s = SimulatedStage(PlantParams(hysteresis_weight=0.0, strain_noise_um=0.0), seed=0)
    s.set_servo(False)
    s.set_voltage([60.0, 0.0, 0.0])
    r = s.advance([0, 0, 0], 0.1)
    free_um = s.params.free_stroke_um * 60.0 / s.params.voltage_max_v
    assert_allclose(r.true_l_um, dc_tip_per_free(s.mechanism)[:, 0] * free_um, atol=1e-6)


def test_modal_frequencies_from_eq4_lie_between_1_and_2_khz(stage: SimulatedStage) -> None:
    f = modal_frequencies_hz(stage.mechanism)
    assert 1000.0 < f[0] < 2000.0
    # The discrete system's poles are exp(λ T) of the continuous modes (exact ZOH).
    poles = np.linalg.eigvals(stage.mechanism.ad)
    w_hz = np.abs(np.log(poles) * stage.servo_rate_hz) / (2 * np.pi)
    assert_allclose(np.sort(w_hz)[::2], f, rtol=1e-6)
    zeta = -np.log(np.abs(poles)) * stage.servo_rate_hz / (2 * np.pi * w_hz)
    assert_allclose(zeta, stage.params.damping_ratio, rtol=1e-6)


def test_static_map_from_gauge_to_pose_is_eq5(stage: SimulatedStage) -> None:
    """Small extensions, where the non-linearities vanish: the slope is eq. 5, not eq. 3."""
    mech = stage.mechanism
    j = mech.geometry_jacobian @ mech.skew @ mech.transmission
    assert_allclose(j, paper.JACOBIAN_EXPERIMENTAL, atol=1e-10)


def test_hysteresis_loop_in_voltage_mode_is_10_to_15_percent() -> None:
    s = SimulatedStage(PlantParams(strain_noise_um=0.0), seed=0)
    s.set_servo(False)
    volts = np.concatenate([np.linspace(0, 120, 121), np.linspace(120, 0, 121)])
    ext = []
    for v in volts:
        s.set_voltage([v, v, v])
        ext.append(s.advance([0, 0, 0], 0.02).true_l_um[0])
    up, down = np.array(ext[:121]), np.array(ext[121:])[::-1]
    stroke = up.max() - up.min()
    width = np.max(down - up) / stroke
    area = np.trapezoid(down - up, volts[:121]) / (stroke * 120.0)
    assert 0.10 <= width <= 0.15
    assert area > 0.05  # a loop, traversed anticlockwise (descending branch above)


def test_servo_tracks_the_gauge_and_hysteresis_disappears(stage: SimulatedStage) -> None:
    _hold(stage, [5.0, 2.0, 8.0])
    r = stage.readings()
    assert_allclose(r.strain_um, [5.0, 2.0, 8.0], atol=0.01)
    assert all(r.servo_on)


def test_sensor_noise_statistics() -> None:
    s = SimulatedStage(seed=7)
    s.advance([3.0, 3.0, 3.0], 0.2)
    readings = [s.advance([3.0, 3.0, 3.0], 0.001) for _ in range(2000)]
    samples = np.array([np.subtract(r.sensor_pose, r.true_pose) for r in readings])
    assert_allclose(samples.std(axis=0), s.params.sensor_noise, rtol=0.08)
    # Unbiased (within 4 standard errors), and fresh every reading (no correlation).
    assert np.all(
        np.abs(samples.mean(axis=0)) < 4 * np.array(s.params.sensor_noise) / np.sqrt(2000)
    )
    lag1 = [np.corrcoef(samples[:-1, k], samples[1:, k])[0, 1] for k in range(3)]
    assert np.all(np.abs(lag1) < 0.1)


def test_reset_returns_to_rest_and_seed_reproduces() -> None:
    a, b = SimulatedStage(seed=11), SimulatedStage(seed=11)
    ra = a.advance([4, 5, 6], 0.05)
    rb = b.advance([4, 5, 6], 0.05)
    assert ra == rb
    a.reset()
    r = a.readings()
    assert r.t_s == 0.0
    assert_allclose(r.true_pose, 0.0, atol=1e-12)


def test_dt_must_be_a_whole_number_of_servo_periods(stage: SimulatedStage) -> None:
    with pytest.raises(ValueError, match="multiple"):
        stage.advance([0, 0, 0], 0.00015)
    with pytest.raises(ValueError, match="stroke"):
        stage.advance([0, 0, 11], 0.001)
