"""The closed loop (controller at 1 kHz, plant at 10 kHz) fused into one compiled kernel.

Python pays ~50 µs per outer tick in calls and small arrays; the experiments need
≥ 200x real time, i.e. ≤ 5 µs per simulated millisecond. ``run_fused`` does the same
arithmetic as ``Controller.update`` followed by ``SimulatedStage.advance`` for n ticks
inside numba, drawing the noise in bulk from the stage's own generators in the same
order, so it reproduces the step-by-step path (tests hold them together).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import numpy as np

from sim.controller import _GATE, _HOLD_WINDOW, _SAT_UM, Controller
from sim.plant import kernel
from sim.plant.stage import SimulatedStage
from sim.types import FloatArray


def _ctrl_update(
    gauge: FloatArray,
    sensor: FloatArray,
    closed: bool,
    dt: float,
    sp: FloatArray,
    cst: FloatArray,
    cfg: FloatArray,
    jac: FloatArray,
    jinv: FloatArray,
    flags: FloatArray,
) -> None:
    """``Controller.update`` on arrays.

    cst rows: integral, last error, in-tolerance time, targets; cfg: kp, ki, tolerance,
    settle, stroke lo, hi, gate, saturation, hold window; flags: ONT x y γ, saturated 1-3.
    """
    serr = np.zeros(3)
    err = np.zeros(3)
    trial = np.zeros(3)
    cmd = np.zeros(3)
    for i in range(3):
        for j in range(3):
            serr[i] += jac[i, j] * (cst[3, j] - gauge[j])
    arrived = True
    for i in range(3):
        arrived = arrived and abs(serr[i]) <= cfg[12] * cfg[6 + i]
    ki_dt = dt if arrived else 0.0
    for i in range(3):
        if closed:
            err[i] = sp[i] - sensor[i]
            cst[1, i] = err[i]
            trial[i] = cst[0, i] + cfg[3 + i] * ki_dt * err[i]
            cmd[i] = sp[i] + cfg[i] * err[i] + trial[i]
        else:
            err[i] = serr[i]
            trial[i] = cst[0, i]
            cmd[i] = sp[i] + trial[i]
    any_sat = False
    for i in range(3):
        raw = jinv[i, 0] * cmd[0] + jinv[i, 1] * cmd[1] + jinv[i, 2] * cmd[2]
        t = min(max(raw, cfg[10]), cfg[11])
        cst[3, i] = t
        sat = abs(t - raw) > cfg[13]
        flags[3 + i] = 1.0 if sat else 0.0
        any_sat = any_sat or sat
    for i in range(3):
        if closed and any_sat:
            reach = jac[i, 0] * cst[3, 0] + jac[i, 1] * cst[3, 1] + jac[i, 2] * cst[3, 2]
            cst[0, i] = reach - sp[i] - cfg[i] * err[i]
        else:
            cst[0, i] = trial[i]
    for i in range(3):
        settled = cst[2, i] >= cfg[9] - 1e-12
        window = cfg[6 + i] * (cfg[14] if settled else 1.0)
        inside = abs(err[i]) <= window
        cst[2, i] = cst[2, i] + dt if inside else 0.0
        flags[i] = 1.0 if inside and cst[2, i] >= cfg[9] - 1e-12 else 0.0


def _fused(
    n_ticks: int,
    steps: int,
    dt: float,
    closed: bool,
    sp: FloatArray,
    cst: FloatArray,
    cfg: FloatArray,
    jac: FloatArray,
    jinv: FloatArray,
    flags: FloatArray,
    sensor: FloatArray,
    strain_noise: FloatArray,
    sensor_noise: FloatArray,
    servo_on: FloatArray,
    vset: FloatArray,
    x: FloatArray,
    volts: FloatArray,
    integ: FloatArray,
    play: FloatArray,
    gauge: FloatArray,
    ad: FloatArray,
    bd: FloatArray,
    thresholds: FloatArray,
    pars: FloatArray,
    geo: tuple[FloatArray, FloatArray, FloatArray, FloatArray, float, float],
) -> None:
    skew, jg, hess, tinv, kappa, span = geo
    pose = np.zeros(3)
    targets = np.zeros(3)
    for k in range(n_ticks):
        _ctrl_update(gauge, sensor, closed, dt, sp, cst, cfg, jac, jinv, flags)
        for i in range(3):
            targets[i] = cst[3, i]
        _servo(
            steps, targets, servo_on, vset, strain_noise[k * steps : (k + 1) * steps],
            x, volts, integ, play, gauge, ad, bd, thresholds, pars,
        )  # fmt: skip
        _pose(x[:3], skew, jg, hess, tinv, kappa, span, pose)
        for i in range(3):
            sensor[i] = pose[i] + sensor_noise[k, i]


def _compile() -> Callable[..., None]:
    global _ctrl_update
    if not kernel.COMPILED:  # pragma: no cover - numba is a declared dependency
        return _fused
    import numba

    jit: Any = numba.njit(cache=True, nogil=True)
    _ctrl_update = jit(_ctrl_update)
    return cast(Callable[..., None], jit(_fused))


_servo, _pose = kernel.servo_run, kernel.pose_scalar
_fused_compiled = _compile()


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
    geo = stage._geo
    _fused_compiled(
        n_ticks, steps, dt, ctrl.mode == "closed", np.array(ctrl.setpoint), cst, cfg, jac,
        jinv, flags, sensor, strain_noise, sensor_noise, stage.servo, stage.voltage_set,
        stage.x, stage.volts, stage.integ, stage.play, stage.gauge, stage._ad, stage._bd,
        stage.thresholds_v, stage.pars, geo,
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
