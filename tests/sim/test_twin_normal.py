"""Normal operation raises no alarm: the whole lifecycle (calibrate on the first 30 s of
random moves, then watch) in both loop modes.

The false-alarm rate asked of each test is 1e-3 an hour (``DetectorConfig``), so three
tests over ten minutes should raise one in ~2000 runs; what keeps the actual rate there
is the noise model's honesty, which these runs check, not the bound.
"""

from __future__ import annotations

import numpy as np
import pytest

from sim.kinematics import StageKinematics
from sim.twin import TwinAlarm, TwinMonitor
from sim.twin.scenario import Recording, Scenario, run_scenario


def lifecycle(rec: Recording, batch: int) -> tuple[TwinMonitor, list[TwinAlarm], np.ndarray]:
    """Feed the recording in batches; the alarms, and the probe residuals once monitoring."""
    mon = TwinMonitor(StageKinematics.default())
    alarms, watched = [], []
    for s in range(0, len(rec), batch):
        p = rec.slice(s, s + batch)
        u = mon.update(p.t_s, p.targets_um, p.gauges_um, p.probes_um)
        alarms += u.alarms
        if u.state == "monitoring":
            watched.append(u.residuals.probe_um[u.residuals.probe_scale < 1.05])
    return mon, alarms, np.concatenate(watched) if watched else np.zeros((0, 3))


@pytest.mark.parametrize("mode", ["open", "closed"])
def test_a_minute_of_random_moves_raises_nothing(mode: str) -> None:
    mon, alarms, probe_res = lifecycle(run_scenario(Scenario(60.0, seed=61, mode=mode)), 50)
    assert mon.state == "monitoring"
    assert alarms == []
    # at rest the probe residual is the probes' noise (25, 12.4, 12.4 nm) and no more
    assert probe_res.shape[0] > 20_000
    assert np.sqrt(np.mean(np.square(probe_res), axis=0)) == pytest.approx(
        [0.025, 0.0124, 0.0124], rel=0.1
    )


@pytest.mark.slow
@pytest.mark.parametrize(("mode", "seed"), [("open", 71), ("closed", 72)])
def test_ten_minutes_of_random_moves_raise_nothing(mode: str, seed: int) -> None:
    """The issue's target, on the simulated stage: zero alarms in 10 minutes."""
    mon, alarms, _ = lifecycle(run_scenario(Scenario(630.0, seed=seed, mode=mode)), 200)
    assert mon.calibration is not None
    assert mon.calibration.duration_s < 31.0
    assert alarms == []
