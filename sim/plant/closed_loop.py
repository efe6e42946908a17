"""Run a controller against the simulated stage on a virtual clock, as fast as the CPU allows.

One outer tick: the controller reads the last readings and sets actuator targets, then
the stage advances one outer period (ten servo periods at 1 kHz / 10 kHz). This is the
same exchange the console's control loop makes with a stage backend, minus the waiting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.controller import Controller, ControllerOutput
from sim.plant.fused import run_fused
from sim.plant.stage import PlantReadings, SimulatedStage
from sim.types import FloatArray


@dataclass(frozen=True)
class Trace:
    """Time series of a run, one row per outer tick: t (s), poses (x µm, y µm, γ µrad)."""

    t_s: FloatArray  # (N,)
    true_pose: FloatArray  # (N, 3)
    sensor_pose: FloatArray  # (N, 3)
    strain_um: FloatArray  # (N, 3)
    targets_um: FloatArray  # (N, 3)
    on_target: FloatArray  # (N,) 1.0 when on target


class ClosedLoop:
    """A stage and a controller stepped together; ``readings`` is the latest exchange."""

    def __init__(self, stage: SimulatedStage, controller: Controller) -> None:
        self.stage = stage
        self.controller = controller
        self.dt_s = 1.0 / controller.config.rate_hz
        stage.steps_for(self.dt_s)  # the outer period must be whole servo periods
        self.readings: PlantReadings = stage.readings()
        self.output: ControllerOutput | None = None

    def _ticks(self, duration_s: float) -> int:
        if not (math.isfinite(duration_s) and duration_s >= 0):  # math: a float, not an array
            raise ValueError("require finite duration_s >= 0")
        return round(duration_s / self.dt_s)

    def tick(self) -> PlantReadings:
        """One outer period: controller update, then the stage advances."""
        r = self.readings
        self.output = self.controller.update(r.strain_um, r.sensor_pose, self.dt_s)
        self.readings = self.stage.advance(self.output.targets_um, self.dt_s)
        return self.readings

    def run(self, duration_s: float, fused: bool = True) -> PlantReadings:
        """Advance duration_s of simulated time (rounded to outer periods).

        ``fused`` runs all ticks in one compiled kernel (``sim.plant.fused``); the result
        is the same as ticking step by step, only ~100 times faster.
        """
        n = self._ticks(duration_s)
        if not fused:
            for _ in range(n):
                self.tick()
            return self.readings
        out = run_fused(self.stage, self.controller, n)
        if out is not None:
            self.output = out
            self.readings = self.stage.readings()
        return self.readings

    def record(self, duration_s: float, per_servo_period: bool = False) -> Trace:
        """Advance duration_s and keep every tick's readings; with ``per_servo_period``, a
        row per servo period (the controller still updates once per tick), so the flexure
        modes show instead of being aliased by the outer rate."""
        n = self._ticks(duration_s)
        sub = self.stage.steps_for(self.dt_s) if per_servo_period else 1
        period = self.dt_s / sub
        t = np.empty(n * sub)
        rows = np.empty((4, n * sub, 3))
        ont = np.empty(n * sub)
        for k in range(n * sub):
            if k % sub == 0:
                r = self.readings
                self.output = self.controller.update(r.strain_um, r.sensor_pose, self.dt_s)
            out = self.output
            assert out is not None
            r = self.readings = self.stage.advance(out.targets_um, period)
            t[k] = r.t_s
            rows[0, k], rows[1, k] = r.true_pose, r.sensor_pose
            rows[2, k], rows[3, k] = r.strain_um, out.targets_um
            ont[k] = 1.0 if out.on_target else 0.0
        return Trace(t, rows[0], rows[1], rows[2], rows[3], ont)
