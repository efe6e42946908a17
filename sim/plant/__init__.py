"""The simulated stage: PZT actuators, amplifiers, strain gauges and their 10 kHz servo,
the compliant mechanism (eq. 4 dynamics, eq. 5 kinematics with the real stage's
non-linearity) and the eddy-current probes. See ``docs/simulation.md``.

Importing it compiles and loads nothing; ``bind()`` (called by ``SimulatedStage``) binds
the compiled kernel, see ``sim.plant.binding``.
"""

from sim.plant.binding import Kernel, KernelUnavailableError, bind
from sim.plant.params import DEFAULT_STROKE, PlantParams
from sim.plant.stage import PlantReadings, SimulatedStage

__all__ = [
    "DEFAULT_STROKE",
    "Kernel",
    "KernelUnavailableError",
    "PlantParams",
    "PlantReadings",
    "SimulatedStage",
    "bind",
]
