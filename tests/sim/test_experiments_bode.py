"""The inner servo loop's frequency response: the linearisation against the simulated
plant, the notch's effect on the flexure modes, the gain margin."""

from __future__ import annotations

import numpy as np
import pytest

from sim.experiments.bode import (
    bode,
    bode_curve,
    default_servos,
    gain_margin,
    kernel_check,
    linearise,
)
from sim.plant import PlantParams


def test_linearisation_matches_the_simulated_plant_across_the_modes() -> None:
    # Magnitude and phase of target → x on the compiled kernel (a small sine about mid
    # stroke, noise off) against the z-domain model: a sample of delay off would move
    # the phase by ωT (36° at 1 kHz), a wrong slope the magnitude.
    for p in kernel_check([200.0, 1271.0, 1434.0, 2749.0]):
        assert p.kernel_db == pytest.approx(p.linear_db, abs=0.1), p
        assert abs((p.kernel_deg - p.linear_deg + 180.0) % 360.0 - 180.0) < 1.0, p


def test_integral_servo_has_unit_gain_at_dc() -> None:
    m = linearise()
    h = m.response(np.array([0.1]), m.c_gauge)[0]
    # J·gauge per pose DOF commanded, at 0.1 Hz: the integral leaves no error
    assert np.allclose(m.jacobian @ h, np.eye(3), atol=1e-3)
    assert m.radius() < 1.0


def test_the_notch_takes_the_lower_modes_out_of_the_loop() -> None:
    f = np.linspace(1200.0, 1500.0, 301)
    now, bare, before = (bode_curve(s, f) for s in default_servos())
    assert max(now.peak_db(f, (1200.0, 1500.0))[:2]) < -5.0  # x, y: well below unity
    assert min(bare.peak_db(f, (1200.0, 1500.0))[:2]) > 5.0  # the same Ki rings there
    assert now.gain_margin > 4.0 * bare.gain_margin
    assert all(c.stable for c in (now, bare, before))


def test_gain_margin_is_where_a_pole_reaches_the_unit_circle() -> None:
    p = PlantParams(servo_notch_hz=0.0)
    gm = gain_margin(p)
    assert 1.0 < gm < 64.0
    assert linearise(p, 0.99 * gm).radius() < 1.0 < linearise(p, 1.01 * gm).radius()


def test_the_frequency_grid_holds_the_modes_and_refuses_nyquist() -> None:
    r = bode(100.0, 4000.0, 50, check=False)
    for m in r.modes_hz:
        assert np.min(np.abs(r.f_hz - m)) == 0.0
    with pytest.raises(ValueError, match="Nyquist"):
        bode(10.0, 5000.0, 50, check=False)
