"""The closed loop (controller at 1 kHz, plant at 10 kHz) run as one compiled kernel.

Python pays microseconds per outer tick in calls and small objects; the experiments
need ≥ 1000x real time, i.e. ≤ 1 µs per simulated millisecond. ``run_fused`` hands the
controller's state vector (``sim.control_law``) to ``SimulatedStage.run_law``, which runs
the same control law, compiled, and the plant for n ticks, then gives the state back.
"""

from __future__ import annotations

import numpy as np

from sim import control_law as law
from sim.controller import Controller, ControllerOutput
from sim.plant.stage import SimulatedStage


def run_fused(stage: SimulatedStage, ctrl: Controller, n_ticks: int) -> ControllerOutput | None:
    """Advance stage and controller n_ticks outer periods in one kernel call, in place.

    Returns the last tick's controller output (None when n_ticks is 0).
    """
    if n_ticks <= 0:
        return None
    st = np.array(ctrl.state, dtype=np.float64)
    out = np.zeros(law.N_OUT)
    stage.run_law(st, np.array(ctrl.law_config), out, 1.0 / ctrl.config.rate_hz, n_ticks)
    ctrl.load_state(st.tolist())
    return ControllerOutput.from_vector(out)
