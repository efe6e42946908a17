"""``SimStage``: the simulated plant of ``sim.plant`` behind the Stage boundary.

Each exchange advances the plant (its 10 kHz inner servo and the mechanism) by ``dt_s`` of
simulated time; the loop thread paces exchanges to the wall clock, tests step them on a
virtual clock as fast as the CPU allows. The simulator also reports its truth (the true
pose and PZT extensions), which a hardware backend leaves ``None``.
"""

from __future__ import annotations

import math

from server.stages import NotConnectedError, Readings, StageInfo
from sim.plant import PlantParams, PlantReadings, SimulatedStage
from sim.types import Actuators


def _readings(r: PlantReadings) -> Readings:
    return Readings(
        t_s=r.t_s,
        strain_um=r.strain_um,
        voltage_v=r.voltage_v,
        sensor_pose=r.sensor_pose,
        true_pose=r.true_pose,
        true_l_um=r.true_l_um,
        servo_on=r.servo_on,
    )


class SimStage:
    """The simulated stage of the paper as a Stage backend."""

    def __init__(
        self, params: PlantParams | None = None, seed: int = 0, rate_hz: float = 1000.0
    ) -> None:
        self.plant = SimulatedStage(params, seed=seed)
        ratio = self.plant.servo_rate_hz / rate_hz
        if not (math.isfinite(ratio) and ratio >= 1 and abs(ratio - round(ratio)) < 1e-9):
            raise ValueError(
                f"loop rate {rate_hz:g} Hz must divide the servo rate "
                f"{self.plant.servo_rate_hz:g} Hz (e.g. 1000, 2000, 500)"
            )
        self.info = StageInfo(
            kind="sim",
            stroke=self.plant.stroke,
            servo_rate_hz=self.plant.servo_rate_hz,
            has_end_effector_sensor=True,
            has_truth=True,
            description="simulated 3RRR stage (sim.plant), eddy-current probes, strain gauges",
        )
        self._connected = False

    def connect(self) -> Readings:
        self._connected = True
        return _readings(self.plant.readings())

    def close(self) -> None:
        self._connected = False

    def exchange(self, targets_um: Actuators, dt_s: float) -> Readings:
        if not self._connected:
            raise NotConnectedError("the simulated stage is closed")
        return _readings(self.plant.advance(targets_um, dt_s))

    def halt(self) -> Readings:
        """Hold where the strain gauges read now: their value becomes the servo's target."""
        if not self._connected:
            raise NotConnectedError("the simulated stage is closed")
        s = self.info.stroke
        gauge = self.plant.readings().strain_um
        hold = [min(max(v, s.min_um), s.max_um) for v in gauge]
        return _readings(self.plant.advance(hold, 0.0))
