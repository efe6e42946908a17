"""The twin's lifecycle: what it learns at connect, when it starts watching, what it does
with rows it cannot judge, and how an alarm is raised, held and raised again."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim.kinematics import StageKinematics
from sim.probes import ProbeErrors
from sim.twin import DetectorConfig, TwinConfig, TwinMonitor
from sim.twin.calibrate import Calibration, calibrate
from sim.twin.scenario import Recording, Scenario, run_scenario

KIN = StageKinematics.default()


@pytest.fixture(scope="module")
def recording() -> Recording:
    return run_scenario(Scenario(duration_s=40.0, seed=81, mode="open"))


@pytest.fixture(scope="module")
def calibration(recording: Recording) -> Calibration:
    w = recording.slice(0, 30_000)
    return calibrate(KIN, w.t_s, w.targets_um, w.gauges_um, w.probes_um)


def feed(mon: TwinMonitor, rec: Recording, batch: int = 100) -> list[str]:
    states = []
    for s in range(0, len(rec), batch):
        p = rec.slice(s, s + batch)
        states.append(mon.update(p.t_s, p.targets_um, p.gauges_um, p.probes_um).state)
    return states


def test_calibration_measures_the_sensors_noise(calibration: Calibration) -> None:
    """What the simulated stage's sensors are given (sim.plant, sim.probes.ProbeErrors)."""
    noise = calibration.noise
    assert noise.gauge_sigma_um == pytest.approx([0.002] * 3, rel=0.1)
    e = ProbeErrors()
    own = np.square(e.noise_um) + np.array([0.0, 1.0, 1.0]) * e.common_noise_um**2
    # the probes' own noise, and a little of the gauges' (through the kinematics)
    assert np.diag(noise.probe_cov_um2) == pytest.approx(own, rel=0.2)
    assert noise.probe_cov_um2[1, 2] == pytest.approx(e.common_noise_um**2, rel=0.2)
    assert calibration.rate_hz == pytest.approx(1000.0)
    assert calibration.rest_points > 60


def test_the_residual_map_takes_out_the_applied_models_error(
    recording: Recording, calibration: Calibration
) -> None:
    """Eq. 5 misses the simulated stage by ~0.18 µm in each probe; the map, fitted on the
    first 30 s, leaves the noise on the next 10 s."""
    rest = recording.slice(30_000, len(recording))
    plain = calibration.model(KIN)
    plain.residual_map = dataclasses.replace(
        calibration.residual_map, coef=np.zeros_like(calibration.residual_map.coef)
    )
    fitted = calibration.model(KIN)
    r_plain = plain.step(rest.t_s, rest.targets_um, rest.gauges_um, rest.probes_um)
    r_fit = fitted.step(rest.t_s, rest.targets_um, rest.gauges_um, rest.probes_um)
    at_rest = r_fit.probe_scale < 1.05
    rms_plain = np.sqrt(np.mean(np.square(r_plain.probe_um[at_rest]), axis=0))
    rms_fit = np.sqrt(np.mean(np.square(r_fit.probe_um[at_rest]), axis=0))
    assert np.all(rms_plain > 0.1)
    assert rms_fit == pytest.approx(np.sqrt(np.diag(calibration.noise.probe_cov_um2)), rel=0.1)


def test_it_calibrates_after_30_s_then_watches(recording: Recording) -> None:
    mon = TwinMonitor(KIN)
    states = feed(mon, recording)
    first = states.index("monitoring")
    assert 299 <= first <= 301  # 30 s of 100-row batches
    assert mon.calibration is not None
    assert mon.thresholds is not None
    kinds = {(lv.signal, lv.kind) for lv in mon.levels()}
    assert {("gauge_1", "step"), ("probes", "drift")} <= kinds


def test_a_stage_at_rest_is_not_enough_to_calibrate(recording: Recording) -> None:
    """Without moves the map cannot be fitted: it keeps calibrating, on a bounded window."""
    cfg = TwinConfig(calibration_s=2.0, max_calibration_s=3.0, min_rest_points=5)
    mon = TwinMonitor(KIN, cfg)
    still = recording.slice(0, 6000)
    held = Recording(still.t_s, np.repeat(still.targets_um[:1], 6000, 0),
                     np.repeat(still.gauges_um[:1], 6000, 0), still.probes_um,
                     still.true_pose)  # fmt: skip
    assert set(feed(mon, held)) == {"calibrating"}
    window = mon._window[0]
    assert window[-1, 0] - window[0, 0] <= 3.0


def test_rows_without_probes_are_left_out(recording: Recording, calibration: Calibration) -> None:
    mon = TwinMonitor(KIN, calibration=calibration)
    p = recording.slice(31_000, 31_100)
    probes = p.probes_um.copy()
    probes[40:45] = np.nan  # five ticks halted or disconnected
    u = mon.update(p.t_s, p.targets_um, p.gauges_um, probes)
    assert len(u.residuals) == 95
    assert u.state == "monitoring"


def test_recalibrate_starts_over(recording: Recording, calibration: Calibration) -> None:
    mon = TwinMonitor(KIN, calibration=calibration)
    assert mon.state == "monitoring"
    mon.recalibrate()
    assert (mon.state, mon.calibration, mon.levels()) == ("calibrating", None, [])


def test_an_alarm_is_held_then_raised_again(recording: Recording, calibration: Calibration) -> None:
    """A probe offset of 0.1 µm for 0.3 s, twice, 3 s apart: one step alarm each time,
    active between its start and a quiet second after its end."""
    rec = recording.slice(30_000, 40_000)
    probes = rec.probes_um.copy()
    for start in (2000, 5000):
        probes[start : start + 300, 1] += 0.1
    rec = dataclasses.replace(rec, probes_um=probes)
    mon = TwinMonitor(KIN, calibration=calibration)
    steps, active = [], []
    for s in range(0, len(rec), 100):
        p = rec.slice(s, s + 100)
        steps += [a for a in mon.update(p.t_s, p.targets_um, p.gauges_um, p.probes_um).alarms
                  if a.kind == "step"]  # fmt: skip
        active.append(("probes", "step") in mon.active())
    assert [a.signal for a in steps] == ["probe_2", "probe_2"]
    assert [round(a.t_s - rec.t_s[0], 1) for a in steps] == [2.0, 5.0]
    assert steps[0].estimate == pytest.approx(0.1, abs=0.01)
    assert active[21]
    assert active[24]
    assert not active[40]


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: DetectorConfig(step_window_s=0.0), "step_window_s > 0"),
        (lambda: DetectorConfig(false_alarms_per_hour=-1.0), "false_alarms_per_hour > 0"),
        (lambda: DetectorConfig(min_gain=0.6), "min_gain < max_gain"),
        (lambda: TwinConfig(calibration_s=200.0), "calibration_s <= max_calibration_s"),
        (lambda: TwinConfig(map_order=4), "map_order must be 0 to 3"),
    ],
)
def test_bad_settings_name_the_limit(build: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        build()  # type: ignore[operator]


def test_calibration_refuses_a_window_too_short(recording: Recording) -> None:
    w = recording.slice(0, 500)
    with pytest.raises(ValueError, match="at least 2000 rows"):
        calibrate(KIN, w.t_s, w.targets_um, w.gauges_um, w.probes_um)


def test_a_calibration_that_ends_mid_move_raises_nothing() -> None:
    """The window's last rows set the model's memory; the first of them may be in a move
    (the servo's history unknown), which must not reach the tests."""
    rec = run_scenario(Scenario(duration_s=33.0, seed=33, mode="open"))
    moving = np.abs(np.diff(rec.targets_um, axis=0)).max(axis=1) > 0.5
    # the window ends 24 rows after a tick in a move: a warm-up as long as the servo's
    # and the probes' memories (8 + 16 rows) would begin in the move
    end = int(np.flatnonzero(moving & (rec.t_s[1:] > 30.01))[0]) + 1 + 24
    mon = TwinMonitor(KIN)
    feed(mon, rec.slice(0, end), batch=end)
    assert mon.state == "monitoring"
    alarms = []
    for s in range(end, len(rec), 100):
        p = rec.slice(s, s + 100)
        alarms += mon.update(p.t_s, p.targets_um, p.gauges_um, p.probes_um).alarms
    assert alarms == []


def test_a_slow_loop_calibrates_once_it_has_the_rows_instead_of_failing(
    recording: Recording,
) -> None:
    """Rows at ~143 Hz (a loop held back by its link on a loaded machine): 20 s of them
    hold fewer rows at rest than the calibration needs, so the twin keeps calibrating until
    they are enough, instead of raising (which stopped the stage process's twin for good)."""
    slow = Recording(*(a[::7] for a in (recording.t_s, recording.targets_um,
                                        recording.gauges_um, recording.probes_um,
                                        recording.true_pose)))  # fmt: skip
    mon = TwinMonitor(KIN, config=TwinConfig(calibration_s=20.0))
    states = feed(mon, slow, batch=10)
    assert "monitoring" in states
    calibrating_until_s = slow.t_s[10 * states.index("monitoring")] - slow.t_s[0]
    assert 21.0 < calibrating_until_s < 40.0
    assert mon.calibration is not None
    assert mon.calibration.rate_hz == pytest.approx(1000 / 7, rel=1e-3)
