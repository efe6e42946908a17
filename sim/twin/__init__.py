"""The digital twin: the stage's model run beside it, and the tests on what differs.

``TwinMonitor`` (``sim.twin.monitor``) is the entry point; ``sim.twin.model`` predicts the
readings (numpy: the reference, and the calibration's batch), ``sim.twin.calibrate``
learns the stage's normal operation at connect, ``sim.twin.kernel`` (through
``sim.twin.fast``) runs the model and the running statistics row by row compiled,
``sim.twin.detect`` decides and names the alarms (``sim.twin.thresholds``,
``sim.twin.hypotheses``, ``sim.twin.gain``, ``sim.twin.stats``), ``sim.twin.scenario``
runs the simulated stage with injected faults for the tests and the benchmark. See
``docs/twin.md``.
"""

from sim.twin.detect import DetectorConfig, Level, Thresholds, TwinAlarm
from sim.twin.model import Residuals, TwinModel
from sim.twin.monitor import TwinConfig, TwinMonitor, TwinState, TwinUpdate

__all__ = [
    "DetectorConfig",
    "Level",
    "Residuals",
    "Thresholds",
    "TwinAlarm",
    "TwinConfig",
    "TwinModel",
    "TwinMonitor",
    "TwinState",
    "TwinUpdate",
]
