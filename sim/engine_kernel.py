"""The simulator's fast ``StageSession``: the controller and the plant stepped together in
the compiled kernel (``sim.plant.closed_loop``), no clock, no threads.

The protocols of ``sim.engine`` run on it unchanged; it is only a faster stepper than
the console's control loop on the virtual clock.
"""

from __future__ import annotations

from sim.controller import Controller, ControllerConfig, LoopMode
from sim.engine import PoseMap, Reading, Series, Triple
from sim.plant import PlantParams, SimulatedStage
from sim.plant.closed_loop import ClosedLoop
from sim.types import Pose
from sim.workspace import StrokeRange

_WAIT_CHUNK_S = 0.001  # on-target is looked at once per simulated millisecond


class KernelSession:
    """A fresh simulated stage from rest with a controller (``config``, eq. 5 default)."""

    def __init__(
        self,
        seed: int = 1,
        params: PlantParams | None = None,
        config: ControllerConfig | None = None,
    ) -> None:
        self.stage = SimulatedStage(params, seed=seed)
        self.controller = Controller(config)
        self.loop = ClosedLoop(self.stage, self.controller)
        self._move_id = 0

    @property
    def stroke(self) -> StrokeRange:
        return self.controller.config.stroke

    @property
    def kinematics(self) -> PoseMap:
        return self.controller.kinematics

    @property
    def tolerance(self) -> Triple:
        return self.controller.config.tolerance

    @property
    def t_s(self) -> float:
        return self.stage.t_s

    def set_mode(self, mode: LoopMode) -> None:
        self.controller.set_mode(mode)

    def move(self, pose: Pose) -> int:
        self.controller.set_setpoint(pose)
        self._move_id += 1
        return self._move_id

    def wait_on_target(self, move_id: int, timeout_s: float) -> bool:
        """Step until on target (or timeout_s of simulated time): True when on target."""
        for _ in range(max(1, round(timeout_s / _WAIT_CHUNK_S))):
            self.loop.run(_WAIT_CHUNK_S)
            if self.loop.output is not None and self.loop.output.on_target:
                return True
        return False

    def dwell(self, t_s: float) -> None:
        self.loop.run(t_s)

    def read(self) -> Reading:
        r, out = self.loop.readings, self.loop.output
        return Reading(r.t_s, r.sensor_pose, r.true_pose, r.strain_um,
                       out is not None and out.on_target)  # fmt: skip

    def record(self, t_s: float) -> Series:
        """Every servo period (10 kHz), so the flexure modes show, not aliased."""
        tr = self.loop.record(t_s, per_servo_period=True)
        return Series(tr.t_s, tr.true_pose, tr.sensor_pose, tr.strain_um, tr.on_target)
