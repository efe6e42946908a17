"""The constants verification and the feed-forward use, held to the simulated plant."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from sim import paper
from sim.controller import ControllerConfig
from sim.controller_config import UnstableConfigError
from sim.experiments.bode import linearise
from sim.plant import PlantParams
from sim.scan import STREAM_CORRECTION_PER_S, ScanLimits, ServoModel
from sim.scan.plant_model import drive_slopes_v_per_um, servo_model


def test_servo_model_defaults_are_the_linearised_plants() -> None:
    want, have = servo_model(), ServoModel()
    assert have.loop_rate_hz == want.loop_rate_hz
    assert_allclose(have.lag_s, want.lag_s, rtol=1e-3)
    assert_allclose(have.lag2_s2, want.lag2_s2, rtol=1e-3)
    assert_allclose(have.follow_band_hz, want.follow_band_hz, atol=0.5)
    assert_allclose(have.plain_band_hz, want.plain_band_hz, atol=0.5)
    assert have.first_mode_hz == pytest.approx(want.first_mode_hz, abs=0.5)


def test_the_lag_model_is_the_low_frequency_response() -> None:
    """H(jω) ≈ 1 − jω m_servo at low ω: the phase lag of the linearised loop, by finite
    frequency, is the servo part of m₁ (m₁ less the hold's Δ/2)."""
    m = linearise()
    f = np.array([0.5])
    h = np.einsum("fii->fi", m.response(f, m.c_pose))[0]
    lag = -np.angle(h) / (2 * np.pi * f[0])
    assert_allclose(lag, np.array(ServoModel().lag_s) - 0.5e-3, rtol=2e-3)


def test_the_feedforward_residual_is_third_order_below_the_band() -> None:
    m, sm = linearise(), servo_model()  # unrounded: the defaults' 4 digits are a 1e-6 floor
    f = np.array([2.0, 4.0])
    w = 2j * np.pi * f
    h = np.einsum("fii->fi", m.response(f, m.c_pose))[:, 0]
    z = (1 - np.exp(-w * 1e-3)) / (w * 1e-3)
    ff = 1 + w * sm.lag_s[0] + w**2 * sm.lag2_s2[0]
    plain, fed = np.abs(1 - h * z), np.abs(1 - h * z * ff)
    assert plain[1] / plain[0] == pytest.approx(2.0, rel=0.01)  # first order without
    assert fed[1] / fed[0] == pytest.approx(8.0, rel=0.05)  # third order with
    assert fed[0] < 1e-4 * plain[0]


def test_drive_defaults_come_from_the_plant_and_the_paper() -> None:
    lim, p = ScanLimits(), PlantParams()
    slope, static = drive_slopes_v_per_um()
    assert lim.slope_v_per_um == pytest.approx(slope, rel=0.01)
    assert static <= lim.static_v_per_um <= 1.01 * static  # rounded up: never too few volts
    assert lim.capacitance_uf == p.stack_capacitance_uf
    assert lim.amplifier_current_a == pytest.approx(paper.AMPLIFIER_POWER_W / p.voltage_max_v)
    assert (lim.voltage_min_v, lim.voltage_max_v) == paper.AMPLIFIER_VOLTAGE_RANGE_V
    cfg = ControllerConfig()
    assert (lim.pzt_velocity_um_s, lim.pzt_accel_um_s2) == (
        cfg.velocity_um_per_s, cfg.accel_um_per_s2,
    )  # fmt: skip
    assert lim.follow_tolerance == cfg.tolerance
    # the slew the current allows, and the plant's own slew through the same slope
    assert lim.slew_limit_um_s == pytest.approx(p.slew_v_per_s / lim.slope_v_per_um)


def test_the_stream_correction_rate_is_stable_with_margin() -> None:
    assert ControllerConfig(ki_per_s=STREAM_CORRECTION_PER_S).closed_loop_radius() < 1.0
    with pytest.raises(UnstableConfigError):
        ControllerConfig(ki_per_s=1.5 * STREAM_CORRECTION_PER_S)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"capacitance_uf": 0.0}, "capacitance_uf must be finite and > 0"),
        ({"voltage_max_v": -30.0}, "voltage_max_v > voltage_min_v"),
        ({"follow_tolerance": (0.1, 0.1)}, "follow_tolerance needs three values"),
        ({"slope_v_per_um": True}, "slope_v_per_um must be a number"),
    ],
)
def test_bad_limits_are_refused(kw: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ScanLimits(**kw)  # type: ignore[arg-type]
