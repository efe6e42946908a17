"""The 10 kHz kernel: compiled and numpy reference agree; servo modes; output maps."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from sim import geometry
from sim.plant import PlantParams, SimulatedStage, bind, kernel, reference
from sim.plant.mechanics import pose_from_lever


def _state(stage: SimulatedStage) -> list[np.ndarray]:
    return [
        a.copy() for a in (stage.x, stage.volts, stage.integ, stage.play, stage.notch, stage.gauge)
    ]


def _run(fn, stage: SimulatedStage, state: list[np.ndarray], targets, on, vset, noise) -> None:  # type: ignore[no-untyped-def]
    x, volts, integ, play, notch, gauge = state
    fn(len(noise), np.asarray(targets, float), np.asarray(on, float), np.asarray(vset, float),
       noise, x, volts, integ, play, notch, gauge, stage._ad, stage._bd, stage.thresholds_v,
       stage.pars)  # fmt: skip


@pytest.mark.parametrize(
    ("targets", "on", "vset"),
    [
        ([5.0, 2.0, 9.5], [1, 1, 1], [0, 0, 0]),  # servo on, a large step: slew and ringing
        ([10.0, 10.0, 10.0], [1, 1, 1], [0, 0, 0]),  # near the amplifier limit: anti-windup
        ([0.0, 0.0, 0.0], [0, 1, 0], [120.0, 0.0, -20.0]),  # voltage mode with hysteresis
    ],
)
def test_compiled_kernel_matches_numpy_reference(targets, on, vset) -> None:  # type: ignore[no-untyped-def]
    stage = SimulatedStage(seed=1)
    noise = 0.002 * np.random.default_rng(0).standard_normal((3000, 3))
    a, b = _state(stage), _state(stage)
    _run(bind().servo_run, stage, a, targets, on, vset, noise)
    _run(reference.servo_run_reference, stage, b, targets, on, vset, noise)
    for got, want in zip(a, b, strict=True):
        assert_allclose(got, want, rtol=1e-10, atol=1e-10)
    assert not np.allclose(a[0], 0.0)  # the run moved the mechanism


@settings(max_examples=40, deadline=None)
@given(
    segments=st.lists(
        st.tuples(
            st.lists(st.floats(-20.0, 120.0), min_size=3, max_size=3),
            st.integers(1, 40),
        ),
        min_size=2,
        max_size=12,
    )
)
def test_play_operators_moving_as_a_prefix_equal_clamping_all(
    segments: list[tuple[list[float], int]],
) -> None:
    """The kernel clamps play operators in order until one stays put; the reference
    clamps every one. Voltage mode, set voltages up and down the range in random order
    and for random times (reversals large and small, mid-slew too): the same operators."""
    stage = SimulatedStage(seed=1)
    a, b = _state(stage), _state(stage)
    for vset, n in segments:
        noise = np.zeros((n, 3))
        _run(bind().servo_run, stage, a, [0, 0, 0], [0, 0, 0], vset, noise)
        _run(reference.servo_run_reference, stage, b, [0, 0, 0], [0, 0, 0], vset, noise)
    for got, want in zip(a, b, strict=True):
        assert_allclose(got, want, rtol=1e-10, atol=1e-10)


def test_kernel_is_compiled_ahead_of_time_and_bound_once() -> None:
    assert bind() is bind()
    assert bind().backend == "aot"  # this process found (or built) the extension


def test_servo_off_holds_the_voltage_and_on_again_is_bumpless() -> None:
    stage = SimulatedStage(PlantParams(strain_noise_um=0.0), seed=0)
    stage.advance([6.0, 6.0, 6.0], 0.1)
    held = stage.readings()
    stage.set_servo((True, False, True))
    r = stage.advance([6.0, 6.0, 6.0], 0.05)
    assert r.servo_on == (True, False, True)
    assert r.voltage_v[1] == pytest.approx(held.voltage_v[1])
    stage.set_servo(True)
    r = stage.advance([6.0, 6.0, 6.0], 0.001)
    assert_allclose(r.voltage_v, held.voltage_v, atol=0.5)
    with pytest.raises(ValueError, match="bool"):
        stage.set_servo((True, False))  # type: ignore[arg-type]


def test_voltage_is_clipped_to_the_amplifier_range_and_slews() -> None:
    stage = SimulatedStage(seed=0)
    stage.set_servo(False)
    stage.set_voltage([500.0, -500.0, 60.0])
    r = stage.advance([0, 0, 0], 0.0001)
    slew = stage.params.slew_v_per_s * 1e-4
    assert_allclose(r.voltage_v, [slew, -slew, slew])
    r = stage.advance([0, 0, 0], 0.01)
    assert_allclose(r.voltage_v, [120.0, -20.0, 60.0])
    # 30 W at 120 V into 1.4 µF: the full span takes about 0.8 ms.
    assert 100e3 < stage.params.slew_v_per_s < 300e3


@given(l1=st.floats(-2.0, 12.0), l2=st.floats(-2.0, 12.0), l3=st.floats(-2.0, 12.0))
@settings(max_examples=40, deadline=None)
def test_quadratic_geometry_matches_exact_loop_closure(l1: float, l2: float, l3: float) -> None:
    stage = _STAGE
    mech = stage.mechanism
    q = mech.transmission @ np.array([l1, l2, l3])
    got = pose_from_lever(mech, q, 0.0, 10.0)
    exact = np.array(geometry.forward(mech.skew @ q))
    assert_allclose(got, exact, atol=1e-3)  # 1 nm, 1 nrad: far below any noise


_STAGE = SimulatedStage(seed=0)


def test_rotation_coupling_vanishes_on_single_pzt_sweeps() -> None:
    mech = _STAGE.mechanism
    q = mech.transmission @ np.array([0.0, 8.0, 0.0])
    assert_allclose(pose_from_lever(mech, q, 0.5, 10.0), pose_from_lever(mech, q, 0.0, 10.0))
    q = mech.transmission @ np.array([8.0, 8.0, 8.0])
    ratio = pose_from_lever(mech, q, 0.017, 10.0)[2] / pose_from_lever(mech, q, 0.0, 10.0)[2]
    assert ratio == pytest.approx(1 - 0.017 * 3 * 0.64)


def test_gauge_non_linearity_is_orthogonal_to_a_line_over_the_stroke() -> None:
    pars = _STAGE.pars
    ext = np.linspace(0.0, 10.0, 2001)[:, None] * np.ones(3)
    dev = reference.gauge_curve_um(ext, pars) - ext
    slope_bias = (dev * ext).sum(axis=0) / (ext * ext).sum(axis=0)
    assert np.all(np.abs(slope_bias) < 1e-3)
    peak = np.abs(dev).max(axis=0) / 10.0
    assert np.all((peak >= 0.01) & (peak <= 0.03))  # 1–3 % of stroke


def test_compiled_outputs_match_the_numpy_output_map() -> None:
    stage = SimulatedStage(seed=2)
    r = stage.advance([7.0, 2.0, 9.0], 0.02)
    span = stage.stroke.max_um - stage.stroke.min_um
    want = pose_from_lever(stage.mechanism, stage.x[:3], stage.params.rotation_coupling, span)
    assert_allclose(r.true_pose, want, rtol=1e-12, atol=1e-12)
    u = stage.pars[kernel.P["free_um_per_v"]] * (
        stage.pars[kernel.P["weight_linear"]] * stage.volts
        + stage.pars[kernel.P["weight_play"]] * stage.play.mean(axis=1)
    )
    tip = stage.mechanism.tip_from_free * u + stage.mechanism.tip_from_lever * stage.x[:3]
    assert_allclose(r.true_l_um, tip, rtol=1e-12)


@pytest.mark.parametrize("slope", [0.76, 1.0])  # play operators stuck (reversal) or all moving
def test_inner_servo_loop_is_stable_with_margin(slope: float) -> None:
    """Small-signal closed loop of servo, amplifier and mechanics (one period of delay):
    every pole inside the unit circle, with room, at either hysteresis slope."""
    st_ = _STAGE
    pr, k = st_.pars, kernel.P
    kp, ki_ts = pr[k["kp_v_per_um"]], pr[k["ki_ts_v_per_um"]]
    du_dv = pr[k["free_um_per_v"]] * slope
    a, b = pr[k["tip_from_free"]], pr[k["tip_from_lever"]]
    ad, bd = st_.mechanism.ad, st_.mechanism.bd
    eye, zero = np.eye(3), np.zeros((3, 3))
    sel = np.hstack([eye, zero])  # q from x = (q, q̇)
    # state z = (x, integral, V); gauge g = a·du/dV·V + b·q
    g_x, g_v = b * sel, a * du_dv * eye
    v_x, v_i, v_v = -(ki_ts + kp) * g_x, eye, -(ki_ts + kp) * g_v
    big = np.block(
        [
            [ad + bd @ (du_dv * v_x), bd @ (du_dv * v_i), bd @ (du_dv * v_v)],
            [-ki_ts * g_x, eye, -ki_ts * g_v],
            [v_x, v_i, v_v],
        ]
    )
    radius = np.max(np.abs(np.linalg.eigvals(big)))
    assert radius < 0.999
    assert radius > 0.98  # the lightly damped modes sit at exp(−ζωT) ≈ 0.984: not a typo


def test_servo_removes_the_hysteresis() -> None:
    """Targets up and down the stroke with the servo on: the tip follows the gauge curve,
    single-valued, so the loop of voltage mode (~12 %) closes to noise."""
    s = SimulatedStage(PlantParams(strain_noise_um=0.0), seed=0)
    levels = np.concatenate([np.linspace(0, 10, 11), np.linspace(10, 0, 11)])
    tips = [s.advance([v, v, v], 0.05).true_l_um[0] for v in levels]
    up, down = np.array(tips[:11]), np.array(tips[11:])[::-1]
    assert np.max(np.abs(down - up)) < 0.001 * 10.0


def test_kernel_noise_is_standard_normal_and_reproducible() -> None:
    """The kernel's own draws (SplitMix64 + ziggurat), read through the probe noise with
    unit sigmas: N(0, 1) by moments, tails and a Kolmogorov-Smirnov test; the same seed
    gives the same draws, another seed others."""
    import scipy.stats

    def draws(seed: int, n: int) -> np.ndarray:
        stage = SimulatedStage(seed=seed)
        const = stage._const.copy()
        const[kernel.SENSOR_UM : kernel.SENSOR_UM + 3] = 1.0
        state, rng = stage._state.copy(), stage._rng.copy()
        out = np.empty((n, 3))
        for k in range(n):
            bind().probe_noise(state, const, rng)
            out[k] = state[kernel.PROBE_NOISE : kernel.PROBE_NOISE + 3]
        return out.ravel()

    z = draws(5, 40_000)
    assert abs(z.mean()) < 0.01
    assert abs(z.std() - 1.0) < 0.01
    assert abs(scipy.stats.kurtosis(z)) < 0.05
    assert scipy.stats.kstest(z, "norm").pvalue > 1e-3
    tail = np.mean(np.abs(z) > 3.0) / (2 * scipy.stats.norm.sf(3.0))  # expect 1 ± 0.1
    assert 0.8 < tail < 1.2
    assert np.array_equal(draws(5, 100), z[:300])
    assert not np.allclose(draws(6, 100), z[:300])


def test_a_warm_start_loads_the_compiled_kernel_without_numba() -> None:
    """This process built (or found) the ahead-of-time extension: a new one loads it, so
    its first tick pays neither numba's import nor its cache loads."""
    import subprocess
    import sys

    bind()
    code = (
        "import sys; from sim.plant import bind; "
        "assert bind().backend == 'aot', bind().backend; "
        "assert 'numba' not in sys.modules, 'numba imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.slow
def test_jit_fallback_runs_the_same_kernel() -> None:
    """MICROSTAGE_KERNEL=jit (numba's JIT, as without a C compiler) gives the run the
    extension gives, to rounding (the plant's fastmath may reassociate)."""
    import json
    import os
    import subprocess
    import sys

    code = (
        "import json; from sim.plant import SimulatedStage, bind; "
        "from sim.plant.closed_loop import ClosedLoop; from sim.controller import Controller; "
        "from sim.types import Pose; s = SimulatedStage(seed=3); c = Controller(); "
        "c.set_mode('closed'); c.set_setpoint(Pose(4.0, -1.0, -300.0)); "
        "loop = ClosedLoop(s, c); loop.run(0.05); r = s.advance(s.targets, 0.001); "
        "print(json.dumps([bind().backend, list(r.true_pose), list(r.strain_um)]))"
    )
    runs = []
    for mode in ("aot", "jit"):
        env = {**os.environ, "MICROSTAGE_KERNEL": mode}
        done = subprocess.run(
            [sys.executable, "-c", code], check=True, env=env, capture_output=True, text=True
        )
        runs.append(json.loads(done.stdout))
    (ba, pa, ga), (bb, pb, gb) = runs
    assert (ba, bb) == ("aot", "jit")
    assert_allclose(pa, pb, rtol=1e-9, atol=1e-9)
    assert_allclose(ga, gb, rtol=1e-9, atol=1e-9)
