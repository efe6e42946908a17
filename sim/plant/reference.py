"""Numpy references of the compiled plant (``sim.plant.kernel``), written for reading.

``servo_run_reference`` advances the plant exactly as ``kernel.servo_run`` does, vectorised
over the three actuators; tests hold the two together. See ``kernel`` for the step order.
"""

from __future__ import annotations

import numpy as np

from sim.plant.kernel import P
from sim.types import FloatArray


def gauge_curve_um(l_um: FloatArray, pars: FloatArray) -> FloatArray:
    """Gauge reading of tip extensions l (µm) without noise: l + a_i·S·p((l − l₀)/S).

    p(s) = s² − ¾s is orthogonal to s on [0, 1], so a straight line through the origin
    fitted over the stroke keeps the true slope: eq. 5 remains the best linear fit.
    """
    s = (l_um - pars[P["stroke_min_um"]]) / pars[P["stroke_span_um"]]
    a = pars[P["nl_1"] : P["nl_3"] + 1]
    return np.asarray(l_um + a * pars[P["stroke_span_um"]] * (s * s - 0.75 * s))


def servo_run_reference(
    n_steps: int,
    targets_um: FloatArray,
    servo_on: FloatArray,
    voltage_set_v: FloatArray,
    noise_um: FloatArray,
    x: FloatArray,
    volts: FloatArray,
    integ: FloatArray,
    play: FloatArray,
    notch: FloatArray,
    gauge: FloatArray,
    ad: FloatArray,
    bd: FloatArray,
    thresholds_v: FloatArray,
    pars: FloatArray,
) -> None:
    """Advance the plant by n_steps servo periods, in place (numpy reference)."""
    kp, ki_ts = pars[P["kp_v_per_um"]], pars[P["ki_ts_v_per_um"]]
    vmin, vmax = pars[P["voltage_min_v"]], pars[P["voltage_max_v"]]
    slew = pars[P["slew_v_per_step"]]
    w_lin, w_play = pars[P["weight_linear"]], pars[P["weight_play"]]
    d, a, b = pars[P["free_um_per_v"]], pars[P["tip_from_free"]], pars[P["tip_from_lever"]]
    on = servo_on > 0.5
    for k in range(n_steps):
        u = d * (w_lin * volts + w_play * play.mean(axis=1))
        gauge[:] = gauge_curve_um(a * u + b * x[:3], pars) + noise_um[k]
        err = targets_um - gauge
        trial = integ + ki_ts * err
        vc = trial + kp * err
        hold = ((vc > vmax) & (err > 0)) | ((vc < vmin) & (err < 0))
        integ[:] = np.where(on & ~hold, trial, integ)
        pi = integ + kp * err
        nb0, nb1, nb2, na1, na2 = pars[P["notch_b0"] : P["notch_a2"] + 1]
        filtered = nb0 * pi + notch[:, 0]
        notch[:, 0] = np.where(on, nb1 * pi - na1 * filtered + notch[:, 1], notch[:, 0])
        notch[:, 1] = np.where(on, nb2 * pi - na2 * filtered, notch[:, 1])
        vc = np.where(on, np.clip(filtered, vmin, vmax), np.clip(voltage_set_v, vmin, vmax))
        volts[:] = np.clip(volts + np.clip(vc - volts, -slew, slew), vmin, vmax)
        play[:] = np.maximum(
            volts[:, None] - thresholds_v, np.minimum(volts[:, None] + thresholds_v, play)
        )
        u = d * (w_lin * volts + w_play * play.mean(axis=1))
        x[:] = ad @ x + bd @ u
