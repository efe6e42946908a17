"""The controller of section 6: feed-forward, outer PI, modes, saturation, on-target."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from sim import paper
from sim.controller import Controller, ControllerConfig, LoopMode, UnreachableError
from sim.plant import SimulatedStage
from sim.types import Pose

POSE = Pose(3.0, -2.0, -400.0)


def _run(stage: SimulatedStage, ctrl: Controller, t_s: float) -> list[bool]:
    r = stage.readings()
    on = []
    for _ in range(round(t_s * 1000)):
        out = ctrl.update(r.strain_um, r.sensor_pose, 0.001)
        r = stage.advance(out.targets_um, 0.001)
        on.append(out.on_target)
    return on


def _settle(ctrl: Controller, strain: object, sensor: Pose | None, n: int = 20):  # type: ignore[no-untyped-def]
    for _ in range(n):
        out = ctrl.update(strain, sensor, 0.001)  # type: ignore[arg-type]
    return out


def test_feed_forward_is_the_inverse_jacobian_once_the_shaped_move_ends() -> None:
    ctrl = Controller()
    ctrl.set_setpoint(POSE)
    first = ctrl.update((0.0, 0.0, 0.0), None, 0.001)
    final = np.linalg.solve(paper.JACOBIAN_EXPERIMENTAL, POSE)
    assert np.all(np.abs(first.targets_um) < np.abs(final))  # shaped: not a jump
    assert ctrl.moving
    out = _settle(ctrl, (0.0, 0.0, 0.0), None)
    assert not ctrl.moving
    assert_allclose(out.targets_um, final)
    assert_allclose(out.reference, POSE)
    other = Controller(ControllerConfig(jacobian=paper.JACOBIAN_THEORETICAL))
    other.set_setpoint(Pose(1.0, 1.0, -100.0))
    out = _settle(other, (0.0, 0.0, 0.0), None)
    assert_allclose(paper.JACOBIAN_THEORETICAL @ out.targets_um, [1.0, 1.0, -100.0])


def test_shaped_reference_is_smooth_and_within_its_limits() -> None:
    cfg = ControllerConfig()
    ctrl = Controller(cfg)
    ctrl.set_setpoint(Pose(10.0, 0.0, -382.0))
    refs = [np.array(ctrl.update((0.0, 0.0, 0.0), None, 1e-4).reference) for _ in range(100)]
    act = np.linalg.solve(paper.JACOBIAN_EXPERIMENTAL, np.array(refs).T).T
    vel = np.diff(act, axis=0) / 1e-4
    assert np.max(np.abs(vel)) <= cfg.velocity_um_per_s * 1.01
    assert np.max(np.abs(np.diff(vel, axis=0) / 1e-4)) <= cfg.accel_um_per_s2 * 1.05
    assert_allclose(refs[-1], [10.0, 0.0, -382.0], atol=1e-9)
    # monotonic along the straight path: no overshoot in the reference itself
    assert np.all(np.diff(act[:, 0]) >= -1e-12)


@pytest.mark.parametrize("mode", ["open", "closed"])
def test_settles_within_tolerance_and_reports_on_target(mode: LoopMode) -> None:
    stage, ctrl = SimulatedStage(seed=2), Controller()
    ctrl.set_mode(mode)
    ctrl.set_setpoint(POSE)
    on = _run(stage, ctrl, 0.4)
    assert on[-1]
    assert not on[0]
    err = np.abs(np.subtract(stage.readings().true_pose, POSE))
    if mode == "closed":
        assert np.all(err < np.array(ctrl.config.tolerance) / 3)
    else:  # the Jacobian's own error remains in open loop, ~1 %
        assert err[2] < 0.03 * abs(POSE.gamma_urad)


def test_closed_loop_beats_open_loop_in_every_dof() -> None:
    errs = {}
    for mode in ("open", "closed"):
        stage, ctrl = SimulatedStage(seed=5), Controller()
        ctrl.set_mode(mode)  # type: ignore[arg-type]
        ctrl.set_setpoint(POSE)
        _run(stage, ctrl, 0.4)
        errs[mode] = np.abs(np.subtract(stage.readings().true_pose, POSE))
    assert np.all(errs["closed"] * 5 < errs["open"])


def test_switching_mode_does_not_jump_the_targets() -> None:
    stage, ctrl = SimulatedStage(seed=4), Controller(ControllerConfig(ki_per_s=400.0))
    ctrl.set_mode("closed")
    ctrl.set_setpoint(POSE)
    _run(stage, ctrl, 0.3)
    r = stage.readings()
    before = ctrl.update(r.strain_um, r.sensor_pose, 0.001).targets_um
    for mode in ("open", "closed"):
        ctrl.set_mode(mode)  # type: ignore[arg-type]
        after = ctrl.update(r.strain_um, r.sensor_pose, 0.001).targets_um
        assert_allclose(after, before, atol=5e-3)  # one easing step, not a jump


def test_after_closed_to_open_at_rest_the_stage_holds_and_is_on_target() -> None:
    """The correction held after the switch is part of the open-loop command, so the
    pose estimate, the error and on-target agree with it (the stage does not move)."""
    stage, ctrl = SimulatedStage(seed=4), Controller()
    ctrl.set_mode("closed")
    ctrl.set_setpoint(POSE)
    _run(stage, ctrl, 0.4)
    held = np.asarray(ctrl.correction)
    assert np.any(np.abs(held) > np.array(ctrl.config.tolerance))  # the case that failed
    true_before = np.asarray(stage.readings().true_pose)
    ctrl.set_mode("open")
    r = stage.readings()
    out = ctrl.update(r.strain_um, r.sensor_pose, 0.001)
    on = _run(stage, ctrl, 0.1)
    assert on[-1]
    assert_allclose(stage.readings().true_pose, true_before, atol=0.05)  # held, not moved
    tol = np.array(ctrl.config.tolerance)
    assert np.all(np.abs(np.subtract(out.pose_estimate, out.reference)) <= tol)
    ctrl.set_setpoint(Pose(1.0, 1.0, -300.0))  # the next open-loop move drops what was held
    _run(stage, ctrl, 0.4)
    assert_allclose(ctrl.correction, (0.0, 0.0, 0.0))


def test_no_windup_at_the_stroke_limit() -> None:
    """A sensor that lies (offset of −30 µrad) drives PZTs to their limit: nothing
    integrates the pose error, so the correction stays at the estimated model error however
    long the saturation lasts, and the targets leave the limit as soon as the probes agree."""
    ctrl = Controller()
    ctrl.set_mode("closed")
    corner = Pose(*(paper.JACOBIAN_EXPERIMENTAL @ [9.99, 9.99, 9.99]))
    ctrl.set_setpoint(corner)
    strain = np.linalg.solve(paper.JACOBIAN_EXPERIMENTAL, corner)
    lying = Pose(corner.x_um, corner.y_um, corner.gamma_urad + 30.0)
    for _ in range(2000):
        out = ctrl.update(strain, lying, 0.001)
    assert all(out.saturated)
    assert not out.on_target
    assert np.max(out.targets_um) == ctrl.config.stroke.max_um
    # The correction is the (lying) model error, not a growing integral.
    assert ctrl.correction.gamma_urad == pytest.approx(-30.0, abs=0.5)
    for _ in range(300):  # truth again: the estimate relearns at its averaging time
        out = ctrl.update(strain, corner, 0.001)
    assert not any(out.saturated)
    assert abs(ctrl.correction.gamma_urad) < 0.1


def test_unreachable_setpoint_is_refused_and_nothing_changes() -> None:
    ctrl = Controller()
    ctrl.set_setpoint(POSE)
    reach = ctrl.check(Pose(0.0, 0.0, -800.0))
    assert not reach.reachable
    with pytest.raises(UnreachableError, match=r"PZT\d would need .* above its max of 10") as exc:
        ctrl.set_setpoint(Pose(0.0, 0.0, -800.0))
    assert exc.value.reachability.limiting is not None
    assert exc.value.reachability.limiting.limit == "max"
    assert ctrl.setpoint == POSE
    with pytest.raises(UnreachableError, match="below its min"):
        ctrl.set_setpoint(Pose(0.0, 0.0, 50.0))


def test_invalid_inputs() -> None:
    with pytest.raises(ValueError, match="finite"):
        Controller().set_setpoint(Pose(float("nan"), 0.0, 0.0))
    with pytest.raises(ValueError, match="mode"):
        Controller().set_mode("half")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="rate_hz"):
        ControllerConfig(rate_hz=0.0)


@given(l1=st.floats(0.0, 10.0), l2=st.floats(0.0, 10.0), l3=st.floats(0.0, 10.0))
@settings(max_examples=50, deadline=None)
def test_reachable_setpoints_round_trip_through_the_feed_forward(
    l1: float, l2: float, l3: float
) -> None:
    ctrl = Controller()
    pose = Pose(*(paper.JACOBIAN_EXPERIMENTAL @ [l1, l2, l3]))
    assert ctrl.check(pose).reachable
    ctrl.set_setpoint(pose)
    out = _settle(ctrl, (l1, l2, l3), None)
    assert_allclose(out.targets_um, [l1, l2, l3], atol=1e-9)
    assert not any(out.saturated)


@given(
    x=st.floats(-30.0, 30.0), y=st.floats(-30.0, 30.0), g=st.floats(-900.0, 100.0),
    offset=st.floats(-50.0, 50.0),
)  # fmt: skip
@settings(max_examples=50, deadline=None)
def test_targets_never_leave_the_stroke(x: float, y: float, g: float, offset: float) -> None:
    """Whatever the setpoint (when accepted) and whatever the probes say."""
    ctrl = Controller()
    ctrl.set_mode("closed")
    try:
        ctrl.set_setpoint(Pose(x, y, g))  # the whole straight path is inside the box too
    except UnreachableError:
        assert not ctrl.check(Pose(x, y, g)).reachable
        return
    for _ in range(50):
        out = ctrl.update((5.0, 5.0, 5.0), Pose(x, y, g + offset), 0.001)
        assert all(0.0 <= t <= 10.0 for t in out.targets_um)


@pytest.mark.parametrize("compiled", [True, False])
def test_update_into_equals_update(compiled: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """The server's per-tick form: the same law on one vector, the same outputs and flag,
    through a move to on target (ideal actuators: the gauges read last tick's targets)."""
    import sim.controller as controller_module
    from sim import control_law

    if compiled:
        from sim.plant import bind

        bind()  # registers the compiled law and tick, as building a simulated stage does
    else:
        monkeypatch.setattr(controller_module, "_compiled_tick", None)
        monkeypatch.setattr(control_law, "compiled_step", None)
    assert (controller_module._compiled_tick is not None) == compiled
    a, b = Controller(), Controller()
    for c in (a, b):
        c.set_mode("closed")
        c.set_setpoint(Pose(3.0, -2.0, -400.0))
    v = np.zeros(3 + 3 + control_law.N_OUT + 1)
    rng = np.random.default_rng(2)
    strain = np.zeros(3)
    flags = []
    for k in range(600):
        pose = Pose(*(a.kinematics.forward(strain) + rng.normal(0, 0.002, 3)))
        has = k % 7 != 3
        out = a.update(tuple(strain), pose if has else None, 1e-3)
        v[0:3], v[3:6] = strain, pose
        flag = b.update_into(v, 0, 3, has, 1e-3, 6)
        o = v[6:].tolist()
        assert flag == out.on_target == (o[-1] == 1.0)
        assert tuple(o[0:3]) == out.targets_um
        assert (tuple(o[3:6]), tuple(o[6:9]), tuple(o[15:18])) == (
            out.reference,
            out.pose_estimate,
            out.correction,
        )
        assert tuple(x > 0.5 for x in o[9:12]) == out.on_target_axes
        assert tuple(x > 0.5 for x in o[12:15]) == out.saturated
        strain = np.array(out.targets_um)
        flags.append(flag)
    assert not flags[0]
    assert flags[-1]
