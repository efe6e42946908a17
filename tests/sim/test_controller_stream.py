"""The control law following a streamed reference, and point-to-point left as it was."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from sim import control_law as law
from sim import paper
from sim.controller import Controller
from sim.controller_config import UnstableConfigError
from sim.engine_kernel import KernelSession
from sim.experiments.scan import follow
from sim.plant import PlantParams, bind
from sim.scan import ScanSpec, build_path, sample
from sim.scan.plant_model import servo_model
from sim.types import Pose

MID = paper.JACOBIAN_EXPERIMENTAL @ np.full(3, 5.0)
START = Pose(float(MID[0]) - 5.0, float(MID[1]), float(MID[2]))
_P2P = slice(0, law.S_STREAM)  # the point-to-point layout, before the stream's slots


def _p2p_state() -> list[float]:
    c = Controller()
    c.set_mode("closed")
    c.set_setpoint(Pose(2.0, -1.0, -300.0))
    return [float(v) for v in c.state]


@pytest.mark.parametrize("compiled", [False, True])
def test_point_to_point_updates_never_read_the_stream_slots(compiled: bool) -> None:
    """With the stream flag clear, garbage in every stream slot changes no bit."""
    cfg = np.array(Controller().law_config)
    clean = _p2p_state()
    dirty = list(clean)
    rng = np.random.default_rng(3)
    for i in range(law.S_STREAM + 1, law.N_STATE):
        dirty[i] = float(rng.uniform(-50.0, 50.0))
    runs = []
    for st in (clean, dirty):
        state, out = np.array(st), np.zeros(law.N_OUT)
        outs = []
        for k in range(40):
            strain = np.array([0.1 * k, 0.05 * k, 0.02 * k])
            sensor = np.array([0.01 * k, -0.02, -3.0 + 0.1 * k])
            if compiled:
                bind().law_step(state, cfg, strain, sensor, k % 3 != 0, 1e-3, out)
            else:
                law.control_law_step(state, cfg, strain, sensor, k % 3 != 0, 1e-3, out)
            outs.append(out.copy())
        runs.append((state, np.array(outs)))
    assert np.array_equal(runs[0][1], runs[1][1])
    assert np.array_equal(runs[0][0][_P2P], runs[1][0][_P2P])


def test_compiled_and_interpreted_streams_agree() -> None:
    c = Controller()
    c.set_mode("closed")
    c.start_stream(c.reference, (1.7e-3,) * 3, (9e-7,) * 3, 500.0)
    cfg = np.array(c.law_config)
    py, nb = [float(v) for v in c.state], np.array(c.state, dtype=float)
    py_out, nb_out = [0.0] * law.N_OUT, np.zeros(law.N_OUT)
    for k in range(60):
        pos, vel, acc = (0.01 * k, 0.0, 0.0), (10.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        for st in (py, nb):
            st[law.S_SPOS : law.S_SPOS + 3] = pos
            st[law.S_SVEL : law.S_SVEL + 3] = vel
            st[law.S_SACC : law.S_SACC + 3] = acc
        strain, sensor = (0.01 * k, 0.0, 0.0), (0.005 * k, 0.001, -0.3)
        law.control_law_step(py, cfg, strain, sensor, True, 1e-3, py_out)
        bind().law_step(nb, cfg, np.array(strain), np.array(sensor), True, 1e-3, nb_out)
    assert_allclose(nb, py, rtol=1e-12, atol=1e-12)
    assert_allclose(nb_out, py_out, rtol=1e-12, atol=1e-12)


def _line(rate_hz: float) -> ScanSpec:
    return ScanSpec("raster", (float(MID[0]), float(MID[1])), float(MID[2]), (10.0, 0.0),
                    lines=1, line_rate_hz=rate_hz)  # fmt: skip


def test_feedforward_cancels_the_servo_lag_of_a_line() -> None:
    """Open loop on a plant without gauge curve, hysteresis and noise: without the
    feed-forward the stage lags a line at speed v by v m₁ (the servo and the hold, from
    the linearised plant); with it, by a few percent of that."""
    plant = PlantParams(sensor_noise=(0.0, 0.0, 0.0), strain_noise_um=0.0,
                        input_nonlinearity=(0.0, 0.0, 0.0), rotation_coupling=0.0,
                        hysteresis_weight=0.0)  # fmt: skip
    sm = servo_model(plant)
    spec = _line(5.0)
    tr = sample(build_path(spec), 1000.0)
    speed = 10.0 / (0.8 / 5.0)
    data = tr.data_mask() & (tr.t_s > tr.t_s[tr.data_mask()][0] + 0.02)  # past the run-up
    errs = []
    for ff in (None, sm):
        rec = follow(KernelSession(params=plant), tr, ff, settle_s=0.05)
        errs.append(float(np.mean(rec.true[data, 0] - tr.position[data, 0])))
    assert errs[0] == pytest.approx(-speed * sm.lag_s[0], rel=0.05)
    assert abs(errs[1]) < 0.03 * abs(errs[0])


def test_stream_start_and_end() -> None:
    c = Controller()
    here = c.reference
    c.set_setpoint(Pose(1.0, 0.0, -100.0))
    with pytest.raises(ValueError, match="starts at rest"):
        c.start_stream(here)
    c.update((0.0, 0.0, 0.0), None, 0.5)  # the move's time passes
    with pytest.raises(ValueError, match="must start at the reference"):
        c.start_stream(Pose(2.0, 0.0, -100.0))
    with pytest.raises(ValueError, match="no stream"):
        c.stream((1.0, 0.0, -100.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    with pytest.raises(UnstableConfigError):
        c.start_stream(c.reference, correction_per_s=5000.0)
    c.start_stream(c.reference)
    assert c.streaming
    assert c.moving
    with pytest.raises(ValueError, match="cannot be switched during a stream"):
        c.set_mode("closed")
    c.stream((1.5, 0.2, -110.0), (100.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    out = c.update((0.0, 0.0, 0.0), None, 1e-3)
    assert out.reference == Pose(1.5, 0.2, -110.0)
    assert not out.on_target
    c.end_stream()
    assert not c.streaming
    assert not c.moving
    assert c.setpoint == Pose(1.5, 0.2, -110.0)
    with pytest.raises(ValueError, match="no stream to end"):
        c.end_stream()


def test_a_setpoint_during_a_stream_continues_from_its_reference() -> None:
    c = Controller()
    c.start_stream(c.reference)
    c.stream((0.01, 0.02, -10.0), (200.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    c.update((0.0, 0.0, 0.0), None, 1e-3)
    c.set_setpoint(Pose(*(float(v) for v in paper.JACOBIAN_EXPERIMENTAL @ np.full(3, 0.5))))
    assert not c.streaming
    # the shaped move starts where the stream was, at its speed: no jump, no kink
    assert law.reference_state(c.state, 0) == pytest.approx((0.01, 200.0, 0.0))


def test_a_scan_holds_where_it_ended_and_settles_on_target() -> None:
    session = KernelSession()
    session.set_mode("closed")
    tr = sample(build_path(_line(20.0)), 1000.0)
    follow(session, tr, servo_model(), settle_s=0.1)
    ctrl = session.controller
    assert ctrl.setpoint == Pose(*(float(v) for v in tr.position[-1]))
    assert session.wait_on_target(0, 0.5)
