"""The mechanism's numpy linear algebra against scipy's: the same numbers to rounding.

``sim.plant.mechanics`` computes the modes (a Cholesky-reduced ``eigh``) and the exact
zero-order hold (a balanced scaling-and-squaring ``expm``) with numpy alone, so that the
console's runtime carries no scipy; scipy (a test dependency) is the reference here.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from sim.plant import PlantParams
from sim.plant import mechanics as m

ROUNDING = 1e-14  # a few tens of ulps: both sides round differently, neither truncates

PLANTS = [
    PlantParams(),
    PlantParams(damping_ratio=0.2, platform_mass_kg=0.08),
    PlantParams(servo_rate_hz=20_000.0, base_stiffness_n_per_um=40.0),
]


def _continuous(mech: m.Mechanism) -> tuple[np.ndarray, np.ndarray]:
    """ẋ = A x + B u of the lever dynamics (eq. 4 with the series stack spring)."""
    minv = np.linalg.inv(mech.mass_kg)
    a = np.block(
        [[np.zeros((3, 3)), np.eye(3)],
         [-minv @ mech.stiffness_n_per_m, -minv @ mech.damping_n_s_per_m]]
    )  # fmt: skip
    b = np.vstack([np.zeros((3, 3)), minv * mech.force_gain_n_per_m])
    return a, b


@pytest.mark.parametrize("params", PLANTS)
def test_modes_equal_scipys_generalised_eigh(params: PlantParams) -> None:
    mech = m.build_mechanism(params)
    w2, phi = m._modes(mech.stiffness_n_per_m, mech.mass_kg)
    w2_ref, phi_ref = scipy.linalg.eigh(mech.stiffness_n_per_m, mech.mass_kg)
    assert_allclose(w2, w2_ref, rtol=ROUNDING)
    signs = np.sign(np.sum(phi * phi_ref, axis=0))  # a mode's sign is arbitrary
    assert_allclose(phi, phi_ref * signs, rtol=0, atol=ROUNDING * np.abs(phi_ref).max())
    assert_allclose(phi.T @ mech.mass_kg @ phi, np.eye(3), atol=ROUNDING)


@pytest.mark.parametrize("params", PLANTS)
def test_zero_order_hold_equals_scipys_expm(params: PlantParams) -> None:
    _assert_hold_is_scipys(params)


def _assert_hold_is_scipys(params: PlantParams) -> None:
    """x⁺ = e^{A T} x + ∫₀ᵀ e^{A s} ds B u, the augmented matrix's exponential, compared in
    balanced coordinates (q, q̇/ω): in µm and µm/s the entries span ten decades, and an
    entry that is a small difference of large ones carries their rounding."""
    mech = m.build_mechanism(params)
    a, b = _continuous(mech)
    aug = np.zeros((9, 9))
    aug[:6, :6], aug[:6, 6:] = a, b
    want = scipy.linalg.expm(aug * params.servo_period_s)[:6]
    got = np.hstack([mech.ad, mech.bd])
    omega = 2.0 * np.pi * m.modal_frequencies_hz(mech).max()  # the fastest mode, rad/s
    d = np.concatenate([np.ones(3), np.full(3, omega), np.ones(3)])
    scale = d[None, :] / d[:6, None]
    err = np.abs((got - want) * scale).max() / np.abs(want * scale).max()
    assert err < 2 * ROUNDING  # over 400 random plants the worst was 7e-15


@settings(max_examples=40, deadline=None)
@given(
    mass_kg=st.floats(0.01, 0.5),
    damping=st.floats(0.005, 0.5),
    base_n_per_um=st.floats(5.0, 100.0),
    stack_n_per_um=st.floats(10.0, 200.0),
    servo_hz=st.sampled_from([5_000.0, 10_000.0, 20_000.0, 40_000.0]),
)
def test_zero_order_hold_equals_scipys_over_plants(
    mass_kg: float, damping: float, base_n_per_um: float, stack_n_per_um: float, servo_hz: float
) -> None:
    """Any plausible plant (modes from a few hundred Hz to ~10 kHz, light to heavy
    damping, servo rates either side of them): the same hold to rounding."""
    params = PlantParams(
        platform_mass_kg=mass_kg,
        damping_ratio=damping,
        base_stiffness_n_per_um=base_n_per_um,
        stack_stiffness_n_per_um=stack_n_per_um,
        servo_rate_hz=servo_hz,
        servo_notch_hz=0.0,
    )
    _assert_hold_is_scipys(params)


@pytest.mark.parametrize("params", PLANTS)
def test_modal_damping_gives_every_mode_its_ratio(params: PlantParams) -> None:
    """Φᵀ C Φ = diag(2ζω) with scipy's modes: the damping built on numpy's is the same."""
    mech = m.build_mechanism(params)
    w2, phi = scipy.linalg.eigh(mech.stiffness_n_per_m, mech.mass_kg)
    modal = phi.T @ mech.damping_n_s_per_m @ phi
    want = np.diag(2.0 * params.damping_ratio * np.sqrt(w2))
    assert_allclose(modal, want, rtol=0, atol=ROUNDING * want.max())
