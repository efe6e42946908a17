"""The twin beside the simulated stage, on the virtual clock: it calibrates on normal
operation, then its probe residual at rest is the probes' noise and normal moves raise
nothing; a probe fault injected into the simulator is named within the issue's times,
announced on the bus, and halts the stage when asked; a calibration applied starts it over.

Each test steps the loop itself and runs the twin's batch (``TwinWatch.poll``) every
50 ms of loop time, as its thread does at 20 Hz on the wall clock.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from server.stage_process.backends.sim import SimStage
from server.stage_process.service import StageService
from tests.console_fixtures import virtual_settings
from tests.twin_moves import BATCH_S, Mover


@pytest.fixture
def service(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[StageService]:
    overrides = getattr(request, "param", {})
    svc = StageService(virtual_settings(tmp_path, **overrides))
    svc.start()
    try:
        yield svc
    finally:
        svc.stop()


def _sim(service: StageService) -> SimStage:
    stage = service.console.stage
    assert isinstance(stage, SimStage)
    return stage


@pytest.mark.slow
def test_calibrated_twin_sees_the_probe_noise_and_no_alarm_in_normal_moves(
    service: StageService,
) -> None:
    mover = Mover(service, seed=5)
    assert mover.twin.status().state == "calibrating"
    mover.calibrated()
    mover.moves(60.0)
    t_rest = service.console.snapshot().t_s
    mover.hold(3.0)
    status = mover.twin.status(since_s=t_rest + 0.1)
    errors = _sim(service).probe_errors
    noise = [math.hypot(errors.noise_um[i], errors.common_noise_um if i else 0.0)
             for i in range(3)]  # fmt: skip
    cols = (status.history.probe1_um, status.history.probe2_um, status.history.probe3_um)
    for configured, col in zip(noise, cols, strict=True):
        r = np.array(col, dtype=float)
        assert len(r) > 250
        rms = float(np.sqrt(np.mean(r**2)))
        assert 0.6 * configured < rms < 1.6 * configured, (rms, configured)
    assert mover.alarms == []
    assert status.active == []
    assert status.recent == []
    assert [e for e in service.bus.since(0) if e.kind == "twin_alarm"] == []
    assert {lv.kind for lv in status.levels} == {"step", "drift", "gain"}
    assert all(lv.threshold is not None for lv in status.levels)
    assert status.cost_us_per_row is not None
    assert status.cost_us_per_row > 0


def test_a_probe_gain_is_named_within_a_second_and_announced(service: StageService) -> None:
    mover = Mover(service, seed=6)
    mover.calibrated()
    stage = _sim(service)
    stage.probe_errors = replace(stage.probe_errors, scale_error=(0.0, 0.02, 0.0))
    after_s = mover.until_alarm(1.0)
    first = mover.alarms[0]
    assert first.signal == "probe_2", mover.alarms
    print(f"probe 2 gain +2 %: {first.signal} {first.kind} after {after_s:.3f} s")
    events = [e for e in service.bus.since(0) if e.kind == "twin_alarm"]
    assert events
    assert events[0].source == "twin"
    data = events[0].data
    assert set(data) == {"signal", "fault", "value", "threshold", "t_s", "estimate", "unit"}
    assert (data["signal"], data["fault"]) == (first.signal, first.kind)
    assert data["value"] > data["threshold"]
    status = mover.twin.status()
    assert ("probe_2", first.kind) in {(a.signal, a.fault) for a in status.active}
    assert service.twin_summary().active == status.active
    assert not service.console.snapshot().halted  # halting is off unless asked


def test_a_probe_drift_of_10_nm_per_s_is_named_within_5_s(service: StageService) -> None:
    mover = Mover(service, seed=7)
    mover.calibrated()
    stage = _sim(service)
    t0 = service.console.snapshot().t_s
    twin = mover.twin
    first = len(mover.alarms)

    def drift_step() -> None:  # the offset grows 10 nm/s, set every batch
        offset = 0.010 * (service.console.snapshot().t_s - t0)
        stage.probe_errors = replace(stage.probe_errors, offset_um=(offset, 0.0, 0.0))

    while len(mover.alarms) == first:
        assert service.console.snapshot().t_s - t0 < 5.0, twin.status().levels
        drift_step()
        mover.moves(BATCH_S)
    alarm = mover.alarms[first]
    assert alarm.signal == "probe_1", mover.alarms
    print(f"probe 1 drift 10 nm/s: {alarm.kind} after {service.console.snapshot().t_s - t0:.2f} s")


@pytest.mark.parametrize("service", [{"twin_halt_on_alarm": True}], indirect=True)
def test_halt_on_alarm_halts_the_stage(service: StageService) -> None:
    mover = Mover(service, seed=8)
    mover.calibrated()
    assert not service.console.snapshot().halted
    stage = _sim(service)
    stage.probe_errors = replace(stage.probe_errors, scale_error=(0.02, 0.0, 0.0))
    mover.until_alarm(1.0)
    service.console.advance(0.002)  # the halt is applied at the next tick
    assert service.console.snapshot().halted
    halts = [e for e in service.bus.since(0) if e.kind == "halt"]
    assert halts
    assert halts[-1].source == "twin"


def test_a_calibration_applied_starts_the_twin_over(service: StageService) -> None:
    mover = Mover(service, seed=9)
    mover.calibrated()
    service.console.revert_calibration("eq5", "test")  # a new kinematics version
    mover.hold(BATCH_S)
    status = mover.twin.status()
    assert status.state == "calibrating"
    assert status.residual is None
    assert status.history.t_s == []


@pytest.mark.parametrize("service", [{"twin": False}], indirect=True)
def test_the_twin_can_be_switched_off(service: StageService) -> None:
    assert service.twin is None
    status = service.twin_status()
    assert (status.enabled, status.state) == (False, "off")
    assert service.twin_summary().state == "off"
