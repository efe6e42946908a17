"""Each fault of issue 27, injected into the simulated stage's readings, is flagged within
its time and named; in normal operation nothing is (the long runs: test_twin_normal.py).

The twin is calibrated once on 30 s of random moves; each fault then appears 3 s into a
fresh run of random moves (either loop mode) watched from a moment at rest 1 s in.
"""

from __future__ import annotations

import numpy as np
import pytest

from sim.kinematics import StageKinematics
from sim.twin import TwinAlarm, TwinMonitor
from sim.twin.calibrate import Calibration, calibrate
from sim.twin.scenario import (
    Fault,
    ProbeDrift,
    ProbeGain,
    Scenario,
    ServoDrop,
    Stiffness,
    StrokeLoss,
    run_scenario,
)

KIN = StageKinematics.default()
GAUGES = ("gauge_1", "gauge_2", "gauge_3")
FAULT_AT_S = 3.0
BATCH = 100  # 10 Hz at 1 kHz, as the stage process runs it


@pytest.fixture(scope="module")
def calibration() -> Calibration:
    rec = run_scenario(Scenario(duration_s=30.0, seed=101, mode="open"))
    return calibrate(KIN, rec.t_s, rec.targets_um, rec.gauges_um, rec.probes_um)


def watch(cal: Calibration, fault: Fault | None, mode: str, until_s: float, seed: int = 7
          ) -> list[TwinAlarm]:  # fmt: skip
    """The alarms of a run of random moves with ``fault``, from a moment at rest after 1 s."""
    rec = run_scenario(Scenario(until_s, seed=seed, mode=mode,  # type: ignore[arg-type]
                                faults=() if fault is None else (fault,)))  # fmt: skip
    still = np.abs(np.diff(rec.targets_um, axis=0)).max(axis=1) < 1e-3
    run = np.convolve(still, np.ones(20), "valid") == 20  # 20 ticks at rest before
    start = int(np.flatnonzero(run & (rec.t_s[20:] > 1.0))[0]) + 20
    mon = TwinMonitor(KIN, calibration=cal)
    alarms = []
    for s in range(start, len(rec), BATCH):
        p = rec.slice(s, s + BATCH)
        alarms += mon.update(p.t_s, p.targets_um, p.gauges_um, p.probes_um).alarms
    return alarms


def after(alarms: list[TwinAlarm]) -> list[TwinAlarm]:
    before = [a for a in alarms if a.t_s < FAULT_AT_S]
    assert before == [], f"alarms before the fault: {before}"
    return sorted(alarms, key=lambda a: a.t_s)


MODES = ["open", "closed"]


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("channel", [1, 2, 3])
@pytest.mark.parametrize("um_per_s", [0.01, -0.01])
def test_probe_drift_of_10_nm_per_s_within_5_s(calibration: Calibration, mode: str,
                                               channel: int, um_per_s: float) -> None:  # fmt: skip
    """Probes 2 and 3 share their noise: the 5.5 nm of their difference shows an offset of
    one of them to the step test too, which may come first."""
    alarms = after(watch(calibration, ProbeDrift(channel, um_per_s, FAULT_AT_S), mode, 8.5))
    assert alarms[0].t_s - FAULT_AT_S < 5.0
    assert {a.signal for a in alarms} == {f"probe_{channel}"}
    drift = next(a for a in alarms if a.kind == "drift")
    assert drift.t_s - FAULT_AT_S < 5.0
    assert np.sign(drift.estimate) == np.sign(um_per_s)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("channel", [1, 2, 3])
@pytest.mark.parametrize("factor", [1.02, 0.98])
def test_probe_gain_of_2_percent_within_1_s(calibration: Calibration, mode: str, channel: int,
                                            factor: float) -> None:  # fmt: skip
    alarms = after(watch(calibration, ProbeGain(channel, factor, FAULT_AT_S), mode, 4.5))
    assert alarms[0].t_s - FAULT_AT_S < 1.0
    assert {a.signal for a in alarms} == {f"probe_{channel}"}
    gain = next(a for a in alarms if a.kind == "gain")
    assert gain.t_s - FAULT_AT_S < 1.0
    # the estimate of the window that crossed, partly before the fault
    assert gain.estimate == pytest.approx(factor - 1.0, abs=0.01)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("axis", [1, 2, 3])
def test_stroke_loss_of_5_percent_seen_by_the_gauge_within_1_s(
    calibration: Calibration, mode: str, axis: int
) -> None:
    alarms = after(watch(calibration, StrokeLoss(axis, 0.95, FAULT_AT_S), mode, 4.5))
    assert alarms[0].t_s - FAULT_AT_S < 1.0
    assert {a.signal for a in alarms} == {f"gauge_{axis}"}
    gain = next(a for a in alarms if a.kind == "gain")
    assert gain.t_s - FAULT_AT_S < 1.0
    assert gain.estimate == pytest.approx(-0.05, abs=0.01)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("axis", [1, 2, 3])
def test_stroke_loss_of_5_percent_after_the_gauge_within_1_s(
    calibration: Calibration, mode: str, axis: int
) -> None:
    """The gauge still reads its target; only the platform falls short: the probes'
    residual points at the actuator. The stroke goes over 0.2 s, at first from one point:
    a gain of one actuator and an offset of the probe it moves most look alike until
    the stage has moved, so the gain test may take longer than the first alarm."""
    fault = StrokeLoss(axis, 0.95, FAULT_AT_S, seen_by_gauge=False)
    alarms = after(watch(calibration, fault, mode, 5.5))
    named = [a for a in alarms if a.signal == f"pzt_{axis}"]
    assert named
    assert named[0].t_s - FAULT_AT_S < 1.0
    gain = next(a for a in alarms if a.kind == "gain")
    assert (gain.signal, gain.t_s - FAULT_AT_S < 2.0) == (f"pzt_{axis}", True)
    assert gain.estimate == pytest.approx(-0.05, abs=0.015)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("axis", [1, 2, 3])
def test_a_dropped_servo_is_a_step_on_its_gauge_within_1_s(
    calibration: Calibration, mode: str, axis: int
) -> None:
    alarms = after(watch(calibration, ServoDrop(axis, FAULT_AT_S), mode, 4.5))
    steps = [a for a in alarms if a.kind == "step"]
    assert steps
    assert steps[0].signal == f"gauge_{axis}"
    assert steps[0].t_s - FAULT_AT_S < 1.0
    assert {a.signal for a in alarms} == {f"gauge_{axis}"}
    assert all(a.kind != "gain" for a in alarms)  # a gauge that stopped is no gain error


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("factor", [1.1, 0.9])
def test_a_stiffer_or_softer_hinge_within_1_s(calibration: Calibration, mode: str,
                                              factor: float) -> None:  # fmt: skip
    """The probes name the mechanism; a gauge may alarm too: its servo now drives
    another mechanism, and the twin's servo model was identified on the old one."""
    alarms = after(watch(calibration, Stiffness(factor, FAULT_AT_S), mode, 4.5))
    assert (alarms[0].signal, alarms[0].t_s - FAULT_AT_S < 1.0) == ("stiffness", True)
    assert {a.signal for a in alarms} - set(GAUGES) == {"stiffness"}
    gain = next(a for a in alarms if a.kind == "gain")
    assert np.sign(gain.estimate) == -np.sign(factor - 1.0)  # stiffer: the platform moves less
