"""One control law: compiled and interpreted agree, kernel and Controller agree; config."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from sim import control_law as law
from sim.controller import Controller, ControllerConfig
from sim.plant import SimulatedStage, bind
from sim.plant.closed_loop import ClosedLoop
from sim.types import Pose


def test_controller_imports_neither_numba_nor_the_simulator() -> None:
    code = (
        "import sim.controller, sys; "
        "assert 'numba' not in sys.modules and 'sim.plant' not in sys.modules, "
        "sorted(m for m in sys.modules if m.startswith(('numba', 'sim.plant')))"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


_configs = st.builds(
    ControllerConfig,
    ki_per_s=st.floats(1.0, 450.0),
    tolerance=st.tuples(st.floats(0.001, 0.5), st.floats(0.001, 0.5), st.floats(0.01, 5.0)),
    settle_window_s=st.floats(0.0, 0.01),
    estimator_tau_s=st.floats(0.001, 0.1),
    model_drift_ratio=st.floats(0.0, 1.0),
    motion_blur_ratio=st.floats(0.0, 2.0),
    move_time_min_s=st.floats(0.0, 0.01),
)
# A move is (pose, loop mode, ticks, hold first?); gamma within the stroke's reach.
_moves = st.lists(
    st.tuples(
        st.tuples(st.floats(-12.0, 12.0), st.floats(-12.0, 12.0), st.floats(-760.0, 0.0)),
        st.sampled_from(["open", "closed"]),
        st.integers(0, 25),
        st.booleans(),
    ),
    min_size=1,
    max_size=4,
)


@given(cfg=_configs, moves=_moves, offset=st.floats(-40.0, 40.0), seed=st.integers(0, 99))
@settings(max_examples=25, deadline=None)
def test_kernel_and_controller_run_the_same_law(  # type: ignore[no-untyped-def]
    cfg: ControllerConfig, moves, offset: float, seed: int
) -> None:
    """Over gains, shaping, estimator settings, saturated corners (unreachable moves are
    refused, reachable ones near a corner clip), mode switches and holds: the compiled
    fused kernel and Controller.update + SimulatedStage.advance give the same run."""
    runs = []
    for fused in (False, True):
        stage, ctrl = SimulatedStage(seed=seed), Controller(cfg)
        loop = ClosedLoop(stage, ctrl)
        outs = []
        for pose, mode, ticks, hold in moves:
            ctrl.set_mode(mode)  # type: ignore[arg-type]
            if hold:
                ctrl.hold()
            elif ctrl.check(Pose(*pose)).reachable:
                ctrl.set_setpoint(Pose(*pose))
            loop.run(ticks / ctrl.config.rate_hz, fused=fused)
            outs.append(loop.output)
        runs.append((loop.readings, outs, list(ctrl.state)))
    (ra, oa, sa), (rb, ob, sb) = runs
    assert_allclose(ra.true_pose, rb.true_pose, rtol=1e-9, atol=1e-9)
    assert_allclose(sa, sb, rtol=1e-9, atol=1e-9)
    for a, b in zip(oa, ob, strict=True):
        assert (a is None) == (b is None)
        if a is not None and b is not None:
            assert_allclose(a.targets_um, b.targets_um, atol=1e-9)
            assert a.saturated == b.saturated
            assert a.on_target_axes == b.on_target_axes
    del offset


@given(
    state=st.lists(st.floats(-20.0, 20.0), min_size=law.N_STATE, max_size=law.N_STATE),
    cfg=_configs,
    strain=st.tuples(*[st.floats(-2.0, 12.0)] * 3),
    sensor=st.tuples(st.floats(-20.0, 20.0), st.floats(-20.0, 20.0), st.floats(-800.0, 50.0)),
    has_sensor=st.booleans(),
    dt=st.sampled_from([1e-3, 2e-3, 5e-4]),
)
@settings(max_examples=200, deadline=None)
def test_compiled_law_equals_the_interpreted_one(  # type: ignore[no-untyped-def]
    state, cfg: ControllerConfig, strain, sensor, has_sensor: bool, dt: float
) -> None:
    """Any state (variances kept positive, mode flag either way), any readings."""
    for i in range(3):
        state[law.S_VAR + i] = abs(state[law.S_VAR + i]) + 1e-6
    py_state, py_out = list(state), [0.0] * law.N_OUT
    nb_state, nb_out = np.array(state), np.zeros(law.N_OUT)
    vec = cfg.law_vector()
    for _ in range(3):
        law.control_law_step(py_state, vec, strain, sensor, has_sensor, dt, py_out)
        bind().law_step(nb_state, np.array(vec), np.array(strain), np.array(sensor),
                        has_sensor, dt, nb_out)  # fmt: skip
    assert_allclose(nb_state, py_state, rtol=1e-12, atol=1e-12)
    assert_allclose(nb_out, py_out, rtol=1e-12, atol=1e-12)


def test_on_target_per_axis_after_the_settling_window() -> None:
    cfg = ControllerConfig(settle_window_s=0.005)
    ctrl = Controller(cfg)
    goal = Pose(1.0, 0.0, -100.0)
    ctrl.set_setpoint(goal)
    strain = np.linalg.solve(cfg.jacobian, goal)
    flags = []
    for _ in range(20):
        flags.append(ctrl.update(strain, None, 0.001).on_target_axes)
    first = next(k for k, f in enumerate(flags) if all(f))
    duration = ctrl.state[law.S_T]
    assert first + 1 == pytest.approx(round((duration + 0.005) * 1000), abs=1)
    off_y = strain + np.linalg.solve(cfg.jacobian, [0.0, 0.1, 0.0])  # y off by 0.1 µm
    out = ctrl.update(off_y, None, 0.001)
    assert out.on_target_axes == (True, False, True)
    assert not out.on_target


def test_config_round_trips_through_its_dict() -> None:
    cfg = ControllerConfig(ki_per_s=200.0, tolerance=(0.05, 0.03, 0.3), settle_window_s=0.004)
    d = cfg.to_dict()
    assert d["tolerance_x_um"] == 0.05
    assert d["tolerance_gamma_urad"] == 0.3
    assert d["settle_window_s"] == 0.004
    assert d["ki_per_s"] == 200.0
    back = ControllerConfig.from_dict(d)
    assert back.to_dict() == d
    assert ControllerConfig.from_dict({"ki_per_s": 100.0}, base=cfg).tolerance == cfg.tolerance
    with pytest.raises(ValueError, match="unknown controller parameter"):
        ControllerConfig.from_dict({"ki": 1.0})


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"ki_per_s": 1200.0}, "unstable outer loop"),  # 1.2 per tick: rings and grows
        ({"ki_per_s": 600.0, "mismatch_ratio": 0.9}, "unstable outer loop"),  # robustness
        ({"settle_window_s": -1.0}, "settle_window_s"),
        ({"tolerance_y_um": 0.0}, "tolerance"),
        ({"estimator_tau_s": 1e-4}, "estimator_tau_s"),
    ],
)
def test_unstable_or_invalid_sets_are_refused(change: dict[str, float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ControllerConfig.from_dict(change)


def test_default_set_is_stable_with_margin() -> None:
    # The slowest pole is the estimator averaging at rest (1 − T/τ = 0.96) seen through
    # a 50 % Jacobian mismatch; the correction's own pole is 1 − ki T = 0.7.
    assert ControllerConfig().closed_loop_radius() < 0.99
    assert ControllerConfig(mismatch_ratio=0.0, estimator_tau_s=0.002).closed_loop_radius() < 0.75
