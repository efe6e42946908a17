"""The 10 kHz loop of the plant: strain gauge, PI servo, amplifier, hysteresis, mechanics.

Two implementations of the same step, which tests hold to agree:

- ``servo_run_reference``: numpy, vectorised over the three actuators, easy to read;
- ``servo_run``: the same arithmetic as scalar loops, compiled by numba (``cache=True``)
  when numba is importable, else the plain-Python function.

One servo period, in order (sample, compute, actuate: a one-period delay as on the DSP):
1. the gauge reads the tip l = a u + b q plus its non-linearity ε(l) and noise;
2. the PI servo sets the command voltage (voltage mode: the set voltage), with
   conditional integration as anti-windup at the amplifier limits;
3. the amplifier slews towards it at its current limit and clips to its range;
4. Prandtl–Ishlinskii play operators give the free extension u = d·H(V) (hysteresis);
5. the mechanism advances exactly (zero-order hold) with u held over the period.

``pars`` packs the scalars, see ``PARS``; ``state`` rows are described in ``sim.plant.stage``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from sim.types import FloatArray

# Order of the scalars in the ``pars`` vector.
PARS = (
    "kp_v_per_um",
    "ki_ts_v_per_um",
    "voltage_min_v",
    "voltage_max_v",
    "slew_v_per_step",
    "weight_linear",
    "weight_play",
    "free_um_per_v",
    "tip_from_free",
    "tip_from_lever",
    "nl_1",
    "nl_2",
    "nl_3",
    "stroke_min_um",
    "stroke_span_um",
)
P = {name: i for i, name in enumerate(PARS)}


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
        vc = np.where(on, np.clip(integ + kp * err, vmin, vmax), np.clip(voltage_set_v, vmin, vmax))
        volts[:] = np.clip(volts + np.clip(vc - volts, -slew, slew), vmin, vmax)
        play[:] = np.maximum(
            volts[:, None] - thresholds_v, np.minimum(volts[:, None] + thresholds_v, play)
        )
        u = d * (w_lin * volts + w_play * play.mean(axis=1))
        x[:] = ad @ x + bd @ u


def _servo_run_scalar(
    n_steps: int,
    targets_um: FloatArray,
    servo_on: FloatArray,
    voltage_set_v: FloatArray,
    noise_um: FloatArray,
    x: FloatArray,
    volts: FloatArray,
    integ: FloatArray,
    play: FloatArray,
    gauge: FloatArray,
    ad: FloatArray,
    bd: FloatArray,
    thresholds_v: FloatArray,
    pars: FloatArray,
) -> None:
    """The same step as ``servo_run_reference`` written as scalar loops for numba."""
    kp, ki_ts, vmin, vmax, slew = pars[0], pars[1], pars[2], pars[3], pars[4]
    w_lin, w_play, d, a, b = pars[5], pars[6], pars[7], pars[8], pars[9]
    l0, span = pars[13], pars[14]
    n_ops = thresholds_v.shape[0]
    u = np.empty(3)
    x_new = np.empty(6)
    for i in range(3):
        u[i] = d * (w_lin * volts[i] + w_play * play[i].sum() / n_ops)
    for k in range(n_steps):
        for i in range(3):
            tip = a * u[i] + b * x[i]
            s = (tip - l0) / span
            gauge[i] = tip + pars[10 + i] * span * (s * s - 0.75 * s) + noise_um[k, i]
            if servo_on[i] > 0.5:
                err = targets_um[i] - gauge[i]
                trial = integ[i] + ki_ts * err
                vc = trial + kp * err
                if not ((vc > vmax and err > 0.0) or (vc < vmin and err < 0.0)):
                    integ[i] = trial
                vc = min(max(integ[i] + kp * err, vmin), vmax)
            else:
                vc = min(max(voltage_set_v[i], vmin), vmax)
            v = volts[i] + min(max(vc - volts[i], -slew), slew)
            v = min(max(v, vmin), vmax)
            volts[i] = v
            acc = 0.0
            for j in range(n_ops):
                z = max(v - thresholds_v[j], min(v + thresholds_v[j], play[i, j]))
                play[i, j] = z
                acc += z
            u[i] = d * (w_lin * v + w_play * acc / n_ops)
        for r in range(6):
            acc = 0.0
            for c in range(6):
                acc += ad[r, c] * x[c]
            for c in range(3):
                acc += bd[r, c] * u[c]
            x_new[r] = acc
        x[:] = x_new


def _pose_scalar(
    q: FloatArray,
    skew: FloatArray,
    jg: FloatArray,
    hess: FloatArray,
    tinv: FloatArray,
    kappa: float,
    span: float,
    out: FloatArray,
) -> None:
    """``mechanics.pose_from_lever`` as scalar loops (exact geometry to second order)."""
    v = np.zeros(3)
    le = np.zeros(3)
    for i in range(3):
        for j in range(3):
            v[i] += skew[i, j] * q[j]
            le[i] += tinv[i, j] * q[j]
    for k in range(3):
        acc = 0.0
        for i in range(3):
            acc += jg[k, i] * v[i]
            for j in range(3):
                acc += 0.5 * hess[k, i, j] * v[i] * v[j]
        out[k] = acc
    cross = le[0] * le[1] + le[1] * le[2] + le[2] * le[0]
    out[2] *= 1.0 - kappa * cross / (span * span)


def _tip_scalar(
    x: FloatArray, volts: FloatArray, play: FloatArray, pars: FloatArray, out: FloatArray
) -> None:
    """True tip extensions l = a u + b q (µm) of a state: no noise, no gauge curve."""
    n_ops = play.shape[1]
    for i in range(3):
        u = pars[7] * (pars[5] * volts[i] + pars[6] * play[i].sum() / n_ops)
        out[i] = pars[8] * u + pars[9] * x[i]


def _compile() -> tuple[Callable[..., None], Callable[..., None], Callable[..., None], bool]:
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a declared dependency
        return _servo_run_scalar, _pose_scalar, _tip_scalar, False
    jit: Any = numba.njit(cache=True, nogil=True)
    return jit(_servo_run_scalar), jit(_pose_scalar), jit(_tip_scalar), True


servo_run, pose_scalar, tip_scalar, COMPILED = _compile()
