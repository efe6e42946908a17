"""The closed loop (controller at 1 kHz, plant at 10 kHz) run as one compiled kernel.

Python pays ~25 µs per outer tick in calls and small arrays; the experiments need
≥ 200x real time, i.e. ≤ 5 µs per simulated millisecond. ``run_fused`` hands the state of
a ``Controller`` and a ``SimulatedStage`` to ``kernel.loop_run``, which does the same
arithmetic as ``Controller.update`` followed by ``SimulatedStage.advance`` for n ticks,
with the noise drawn in bulk from the stage's own generators in the same order, so it
reproduces the step-by-step path (tests hold them together); then writes the state back.
"""

from __future__ import annotations

import numpy as np

from sim.controller import _GATE, _HOLD_WINDOW, _SAT_UM, Controller
from sim.plant import kernel
from sim.plant.stage import SimulatedStage
from sim.types import FloatArray


def _controller_arrays(ctrl: Controller) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    c = ctrl.config
    cfg = np.array(
        [
            *c.kp,
            *c.ki_per_s,
            *c.tolerance,
            c.settle_s,
            c.stroke.min_um,
            c.stroke.max_um,
            _GATE,
            _SAT_UM,
            _HOLD_WINDOW,
        ]
    )
    cst = np.array([ctrl._integ, ctrl._last_error, ctrl._in_tol_s, ctrl._targets])
    jac = np.ascontiguousarray(ctrl.kinematics.jacobian)
    jinv = np.ascontiguousarray(ctrl.kinematics.inverse_jacobian)
    return cfg, cst, jac, jinv


def run_fused(stage: SimulatedStage, ctrl: Controller, n_ticks: int) -> FloatArray:
    """Advance stage and controller n_ticks outer periods in one kernel call, in place.

    Returns the last tick's flags: on-target x, y, γ then saturated PZT1…3 (1.0 = true).
    """
    dt = 1.0 / ctrl.config.rate_hz
    steps = stage.steps_for(dt)
    cfg, cst, jac, jinv = _controller_arrays(ctrl)
    flags = np.zeros(6)
    if n_ticks <= 0:
        return flags
    sensor = np.array(stage.readings().sensor_pose)
    strain_noise = stage.params.strain_noise_um * stage._rng_strain.standard_normal(
        (n_ticks * steps, 3)
    )
    sensor_noise = np.asarray(stage.params.sensor_noise) * stage._rng_sensor.standard_normal(
        (n_ticks, 3)
    )
    ctrl_arrays = (np.array(ctrl.setpoint), cst, cfg, jac, jinv, flags)
    plant = (
        stage.servo, stage.voltage_set, stage.x, stage.volts, stage.integ, stage.play,
        stage.gauge, stage._ad, stage._bd, stage.thresholds_v, stage.pars,
    )  # fmt: skip
    kernel.loop_run(
        n_ticks, steps, dt, ctrl.mode == "closed", ctrl_arrays, sensor, strain_noise,
        sensor_noise, plant, stage._geo,
    )  # fmt: skip
    ctrl._integ = cst[0].tolist()
    ctrl._last_error = (float(cst[1, 0]), float(cst[1, 1]), float(cst[1, 2]))
    ctrl._in_tol_s = cst[2].tolist()
    ctrl._targets = (float(cst[3, 0]), float(cst[3, 1]), float(cst[3, 2]))
    stage.targets = cst[3].copy()
    stage._steps += n_ticks * steps
    stage.t_s = stage._steps / stage.servo_rate_hz
    stage._sensor_noise = sensor_noise[-1].copy()
    return flags
