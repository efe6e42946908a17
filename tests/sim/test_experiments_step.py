"""The step experiment's metrics: the commanded step, overshoot on the truth and on the
probes, DOFs not stepped; on canned traces and on the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.controller import LoopMode
from sim.engine import Reading, Series
from sim.experiments.step import step, step_on
from sim.plant import PlantParams
from sim.types import Pose

ZETA = 0.6  # a second-order step: overshoot exp(−πζ/√(1 − ζ²)) = 9.48 %
OVERSHOOT = 100.0 * math.exp(-math.pi * ZETA / math.sqrt(1.0 - ZETA**2))
QUIET = PlantParams(sensor_noise=(0.0, 0.0, 0.0), strain_noise_um=0.0)
MID = Pose(0.0, 0.0, -382.0)


def _second_order(t_s: np.ndarray) -> np.ndarray:
    wd = math.pi / 0.002  # the peak at 2 ms, on a sample
    wn = wd / math.sqrt(1.0 - ZETA**2)
    env = np.exp(-ZETA * wn * t_s)
    return 1.0 - env * (np.cos(wd * t_s) + ZETA / math.sqrt(1.0 - ZETA**2) * np.sin(wd * t_s))


class CannedSession:
    """A stage session whose recording is given: x steps 2 µm by a second-order response,
    y holds with a 30 nm bump, γ sits 5 µrad off its setpoint all along (an open loop's
    model error); the probes read the truth, but for one reading ``probe_bump`` off."""

    stroke = None
    kinematics = None
    tolerance = (0.08, 0.04, 0.45)

    def __init__(self, start: Pose, probe_bump: float = 0.0) -> None:
        self.start = start
        self.t = np.arange(1, 3001) * 1e-4
        x = start.x_um + 2.0 * _second_order(self.t)
        y = start.y_um + 0.03 * np.exp(-(((self.t - 0.005) / 0.001) ** 2))
        g = np.full_like(self.t, start.gamma_urad + 5.0)
        self.true = np.column_stack([x, y, g])
        self.sensor = self.true.copy()
        self.sensor[100, 0] += probe_bump  # one reading that lies

    def set_mode(self, mode: LoopMode) -> None: ...

    def move(self, pose: Pose) -> int:
        return 1

    def wait_on_target(self, move_id: int, timeout_s: float) -> bool:
        return True

    def dwell(self, t_s: float) -> None: ...

    def read(self) -> Reading:
        true = Pose(self.start.x_um, self.start.y_um, self.start.gamma_urad + 5.0)
        return Reading(0.0, true, true, (0.0, 0.0, 0.0), True)

    def record(self, t_s: float) -> Series:
        n = len(self.t)
        return Series(self.t, self.true, self.sensor, np.zeros((n, 3)), np.ones(n))


def test_overshoot_is_of_the_commanded_step_and_zero_for_dofs_not_stepped() -> None:
    session = CannedSession(MID, probe_bump=1.0)
    desired = Pose(2.0, 0.0, -382.0)
    m = step_on(session, desired, "open", 0.3, MID).metrics  # type: ignore[arg-type]
    assert m.commanded_step == pytest.approx((2.0, 0.0, 0.0))
    assert m.stepped == (True, False, False)
    assert m.overshoot_percent[0] == pytest.approx(OVERSHOOT, rel=1e-3)
    assert m.overshoot[0] == pytest.approx(2.0 * OVERSHOOT / 100.0, rel=1e-3)
    # γ read 5 µrad off the setpoint held: not a 5 µrad step, so no percentage of it
    assert m.overshoot_percent[1:] == (0.0, 0.0)
    assert m.overshoot[1] == pytest.approx(0.03, rel=1e-3)  # y's bump, in µm
    assert m.overshoot[2] == pytest.approx(0.0, abs=1e-12)
    # the probes' lying reading is 1 µm past the final value: 50 % of the step
    assert m.measured_overshoot_percent[0] == pytest.approx(50.0, rel=1e-3)
    assert m.measured_overshoot[0] == pytest.approx(1.0, rel=1e-3)


def test_from_rest_the_step_is_from_the_pose_read_there() -> None:
    session = CannedSession(Pose(0.0, 0.0, 0.0))
    m = step_on(session, Pose(2.0, 0.0, 0.0), "open", 0.3).metrics  # type: ignore[arg-type]
    assert m.commanded_step == pytest.approx((2.0, 0.0, -5.0))  # γ read 5 µrad off
    assert m.stepped == (True, False, True)


def test_open_loop_small_step_overshoot_is_taken_on_the_step_commanded() -> None:
    # From (0, 0, −382) the open loop's true x starts ~0.27 µm off its setpoint: against
    # the pose read, a 0.1 µm step looked like a step down and its whole rise overshoot.
    r = step(Pose(0.1, 0.0, -382.0), loops=("open",), start=MID, seed=1)
    m = r.runs[0].metrics
    assert m.commanded_step == pytest.approx((0.1, 0.0, 0.0))
    assert m.overshoot_percent[0] < 5.0
    assert m.overshoot_percent[2] == 0.0  # γ not stepped, whatever it reads
    # one 25 nm reading noise: the probes' overshoot of 0.1 µm is mostly their noise
    assert m.measured_overshoot_percent[0] > 30.0


@pytest.mark.parametrize(
    ("desired", "dof"),
    [(Pose(0.1, 0.0, -382.0), 0), (Pose(1.0, 0.0, -382.0), 0), (Pose(10.0, 0.0, -382.0), 0),
     (Pose(0.0, 0.0, -282.0), 2)],
)  # fmt: skip
def test_without_noise_the_controller_overshoots_no_step_by_more_than_1_percent(
    desired: Pose, dof: int
) -> None:
    r = step(desired, start=MID, params=QUIET)
    for run in r.runs:
        assert run.metrics.stepped[dof]
        assert run.metrics.overshoot_percent[dof] < 1.0, run.mode
        assert run.metrics.on_target_s is not None


@pytest.mark.parametrize(
    "desired", [Pose(10.0, 0.0, -382.0), Pose(1.0, 0.0, -382.0), Pose(0.0, 5.0, -382.0)]
)
def test_closed_loop_on_target_means_the_truth_is_within_tolerance(desired: Pose) -> None:
    # A move in x alone changes y's and γ's model error too: their estimates must relearn
    # it before on-target, not trust the old point's (y was 0.065 µm off at on-target).
    run = step(desired, loops=("closed",), start=MID, params=QUIET).runs[0]
    ont = run.metrics.on_target_s
    assert ont is not None
    after = run.trace.t_s >= ont - 1e-9
    err = np.abs(run.trace.true_pose[after] - np.array(desired))
    assert np.all(err <= np.array((0.08, 0.04, 0.45))), err.max(axis=0)
