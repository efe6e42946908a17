"""The 10 kHz loop of the plant: strain gauge, PI servo, amplifier, hysteresis, mechanics.

Everything numba compiles lives in this one file, because numba's cache checks only the
file of the function it compiles: a caller in another file would keep a stale callee.
``servo_run`` (the 10 kHz plant), ``pose_scalar`` and ``tip_scalar`` (its outputs) and
``loop_run`` (``sim.control_law`` and the plant fused, for ``sim.plant.fused``) are scalar loops,
compiled with ``cache=True`` when numba is importable, else plain Python. Their numpy
references are ``sim.plant.reference.servo_run_reference`` and
``sim.plant.mechanics.pose_from_lever``; tests hold each pair together.

One servo period, in order (sample, compute, actuate: a one-period delay as on the DSP):
1. the gauge reads the tip l = a u + b q plus its non-linearity ε(l) and noise;
2. the PI servo sets the command voltage (voltage mode: the set voltage), with
   conditional integration as anti-windup at the amplifier limits, through a notch
   filter (a biquad, as PI's 0x08000100) that keeps it from exciting the flexure modes;
3. the amplifier slews towards it at its current limit and clips to its range;
4. Prandtl–Ishlinskii play operators give the free extension u = d·H(V) (hysteresis);
5. the mechanism advances exactly (zero-order hold) with u held over the period.

``pars`` packs the scalars, see ``PARS``; ``state`` rows are described in ``sim.plant.stage``.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import numpy as np

from sim import control_law
from sim.types import FloatArray

_log = logging.getLogger(__name__)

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
    "notch_b0",
    "notch_b1",
    "notch_b2",
    "notch_a1",
    "notch_a2",
)
P = {name: i for i, name in enumerate(PARS)}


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
    notch: FloatArray,
    gauge: FloatArray,
    ad: FloatArray,
    bd: FloatArray,
    thresholds_v: FloatArray,
    pars: FloatArray,
) -> None:
    """Advance the plant n_steps servo periods in place (scalar loops for numba).

    One function on purpose (longer than the house's 40 lines): split into per-actuator
    helpers, numba ran it at half the speed.
    """
    kp, ki_ts, vmin, vmax, slew = pars[0], pars[1], pars[2], pars[3], pars[4]
    w_lin, w_play, d, a, b = pars[5], pars[6], pars[7], pars[8], pars[9]
    l0, span = pars[13], pars[14]
    nb0, nb1, nb2, na1, na2 = pars[15], pars[16], pars[17], pars[18], pars[19]
    n_ops = thresholds_v.shape[0]
    u = np.empty(3)
    x_new = np.empty(6)
    _tip_free(volts, play, pars, u)
    for k in range(n_steps):
        for i in range(3):
            tip = a * u[i] + b * x[i]  # 1. gauge sample
            s = (tip - l0) / span
            gauge[i] = tip + pars[10 + i] * span * (s * s - 0.75 * s) + noise_um[k, i]
            if servo_on[i] > 0.5:  # 2. PI servo, conditional integration
                err = targets_um[i] - gauge[i]
                trial = integ[i] + ki_ts * err
                vc = trial + kp * err
                if not ((vc > vmax and err > 0.0) or (vc < vmin and err < 0.0)):
                    integ[i] = trial
                pi = integ[i] + kp * err
                vc = nb0 * pi + notch[i, 0]  # notch, direct form II transposed
                notch[i, 0] = nb1 * pi - na1 * vc + notch[i, 1]
                notch[i, 1] = nb2 * pi - na2 * vc
                vc = min(max(vc, vmin), vmax)
            else:
                vc = min(max(voltage_set_v[i], vmin), vmax)
            v = min(max(volts[i] + min(max(vc - volts[i], -slew), slew), vmin), vmax)  # 3.
            volts[i] = v
            acc = 0.0
            for j in range(n_ops):  # 4. play operators
                z = max(v - thresholds_v[j], min(v + thresholds_v[j], play[i, j]))
                play[i, j] = z
                acc += z
            u[i] = d * (w_lin * v + w_play * acc / n_ops)
        for r in range(6):  # 5. exact ZOH of the mechanism
            acc = 0.0
            for c in range(6):
                acc += ad[r, c] * x[c]
            for c in range(3):
                acc += bd[r, c] * u[c]
            x_new[r] = acc
        x[:] = x_new


def _tip_free(volts: FloatArray, play: FloatArray, pars: FloatArray, out: FloatArray) -> None:
    """Free extensions u = d·H(V) (µm) from the amplifier voltages and play operators."""
    n_ops = play.shape[1]
    for i in range(3):
        out[i] = pars[7] * (pars[5] * volts[i] + pars[6] * play[i].sum() / n_ops)


def _tip_scalar(
    x: FloatArray, volts: FloatArray, play: FloatArray, pars: FloatArray, out: FloatArray
) -> None:
    """True tip extensions l = a u + b q (µm) of a state: no noise, no gauge curve."""
    _tip_free(volts, play, pars, out)
    for i in range(3):
        out[i] = pars[8] * out[i] + pars[9] * x[i]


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


def _readings_scalar(
    x: FloatArray,
    volts: FloatArray,
    play: FloatArray,
    pars: FloatArray,
    geo: tuple[FloatArray, FloatArray, FloatArray, FloatArray, float, float],
    out: FloatArray,
) -> None:
    """True pose into out[0:3] and true tip extensions into out[3:6], in one call (each
    call from Python costs microseconds of argument unboxing)."""
    skew, jg, hess, tinv, kappa, span = geo
    _pose_scalar(x[:3], skew, jg, hess, tinv, kappa, span, out[:3])
    _tip_scalar(x, volts, play, pars, out[3:6])


# --- the closed loop: the control law (``sim.control_law``, compiled here) and the plant ---
_law_step = control_law.control_law_step
# numba caches a function by its own file and bytecode only: the fused loop inlines the
# control law from another file, so a digest of that file rides in its closure, and
# numba's cache key (which hashes closure contents) changes with the law's source.
_LAW_DIGEST = hashlib.sha256(Path(control_law.__file__).read_bytes()).hexdigest()


def _make_loop_run(law_digest: str) -> Callable[..., None]:
    def _loop_run_scalar(
        n_ticks: int,
        steps: int,
        dt: float,
        law: tuple[FloatArray, FloatArray, FloatArray],
        sensor: FloatArray,
        strain_noise: FloatArray,
        sensor_noise: FloatArray,
        plant: tuple[FloatArray, ...],
        geo: tuple[FloatArray, FloatArray, FloatArray, FloatArray, float, float],
    ) -> None:
        """n_ticks outer periods: control law, then ``steps`` servo periods, then the probes
        read the pose. law = (state, config, output) vectors of ``sim.control_law``;
        plant = the arguments of ``servo_run`` from servo_on on, targets and noise left out."""
        if len(law_digest) == 0:  # never: the digest is here for numba's cache key
            return
        st, cfg, out = law
        servo_on, vset, x, volts, integ, play, notch, gauge, ad, bd, thresholds, pars = plant
        skew, jg, hess, tinv, kappa, span = geo
        pose = np.zeros(3)
        targets = np.zeros(3)
        for k in range(n_ticks):
            _law_step(st, cfg, gauge, sensor, True, dt, out)
            for i in range(3):
                targets[i] = out[i]
            _servo_run_scalar(
                steps, targets, servo_on, vset, strain_noise[k * steps : (k + 1) * steps],
                x, volts, integ, play, notch, gauge, ad, bd, thresholds, pars,
            )  # fmt: skip
            _pose_scalar(x[:3], skew, jg, hess, tinv, kappa, span, pose)
            for i in range(3):
                sensor[i] = pose[i] + sensor_noise[k, i]

    return _loop_run_scalar


_loop_run_scalar = _make_loop_run(_LAW_DIGEST)


def _compile() -> bool:
    """Replace the scalar functions by their numba versions, callees first, in place:
    callers resolve these module globals when they are first compiled."""
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a declared dependency
        return False
    g = globals()
    compiled = {}
    cache = True
    for name in _SCALAR:
        # Helpers are inlined into their callers at numba's IR level: a call between
        # compiled functions marshals every array argument (a split servo step ran at
        # half speed).
        inline: Literal["never", "always"] = "never" if name in _ENTRY_POINTS else "always"
        # The plant's arithmetic may be reassociated (2x faster, differences at 1e-16);
        # the control law must not, so that the compiled law equals the interpreted one.
        fast = name in _FASTMATH
        try:
            compiled[name] = numba.njit(cache=cache, nogil=True, inline=inline, fastmath=fast)(
                g[name]
            )
        except RuntimeError as exc:  # no writable cache directory: compile every run
            _log.warning("numba cannot cache the plant kernels (%s); set NUMBA_CACHE_DIR", exc)
            cache = False
            compiled[name] = numba.njit(cache=False, nogil=True, inline=inline, fastmath=fast)(
                g[name]
            )
        g[name] = compiled[name]
    return True


_SCALAR = (
    "_tip_free",
    "_servo_run_scalar",
    "_tip_scalar",
    "_pose_scalar",
    "_readings_scalar",
    "_law_step",
    "_loop_run_scalar",
)
_FASTMATH = ("_tip_free", "_servo_run_scalar", "_tip_scalar", "_pose_scalar", "_readings_scalar")
# Called from Python: compiled as functions of their own (and inlined nowhere).
_ENTRY_POINTS = (
    "_servo_run_scalar",
    "_tip_scalar",
    "_pose_scalar",
    "_readings_scalar",
    "_loop_run_scalar",
)
COMPILED = _compile()
servo_run: Callable[..., None] = globals()["_servo_run_scalar"]
tip_scalar: Callable[..., None] = globals()["_tip_scalar"]
pose_scalar: Callable[..., None] = globals()["_pose_scalar"]
readings_scalar: Callable[..., None] = globals()["_readings_scalar"]
loop_run: Callable[..., None] = globals()["_loop_run_scalar"]
# The control law as compiled into ``loop_run`` (tests hold it to the interpreted one).
law_step: Callable[..., None] = globals()["_law_step"]
