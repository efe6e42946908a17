"""The 10 kHz loop of the plant: strain gauge, PI servo, amplifier, hysteresis, mechanics.

Everything numba compiles lives in this one file, because numba's cache checks only the
file of the function it compiles: a caller in another file would keep a stale callee.
The plant crosses the boundary as two flat float64 vectors, its state (offsets ``X`` …
``PLAY``) and its constants (``AD`` … ``THRESH``), read by fixed offsets inside: numba
unboxes each array argument of a call from Python for ~60 ns and each ``reshape`` costs
~30 ns, which at 1 kHz ticks is most of the budget. ``advance_packed`` (one outer tick of
the plant, readings included), ``loop_run`` (``sim.control_law`` and the plant fused, for
``sim.plant.fused``) and ``readings_packed`` are the entry points. Importing this
module compiles nothing: ``sim.plant.binding.bind()`` returns them compiled, ahead of
time (``sim.plant.aot``: a small extension, no numba import at run time) or else by
numba's JIT (``cache=True``), never as plain Python. The noise is drawn inside: two
SplitMix64 streams (gauges, probes; their states in a uint64 vector the stage owns) and
a 256-layer ziggurat for the normal deviates, ~4 ns a draw. The numpy
references are ``sim.plant.reference.servo_run_reference`` (``Kernel.servo_run``) and
``sim.plant.mechanics.pose_from_lever``; tests hold each pair together.

One servo period, in order (sample, compute, actuate: a one-period delay as on the DSP):
1. the gauge reads the tip l = a u + b q plus its non-linearity ε(l) and noise;
2. the PI servo sets the command voltage (voltage mode: the set voltage), with
   conditional integration as anti-windup at the amplifier limits, through a notch
   filter (a biquad, as PI's 0x08000100) that keeps it from exciting the flexure modes;
3. the amplifier slews towards it at its current limit and clips to its range;
4. Prandtl–Ishlinskii play operators give the free extension u = d·H(V) (hysteresis);
5. the mechanism advances exactly (zero-order hold) with u held over the period.

``pars`` packs the scalars, see ``PARS``; ``sim.plant.stage`` names the state's parts.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from sim import control_law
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
    "notch_b0",
    "notch_b1",
    "notch_b2",
    "notch_a1",
    "notch_a2",
)
P = {name: i for i, name in enumerate(PARS)}


# --- the packed plant: offsets into the state and constant vectors ---
# state: q and q̇ (6), amplifier V, integrator, notch (3x2), gauge reading (µm)
X, VOLTS, INTEG, NOTCH, GAUGE = 0, 6, 9, 12, 18
# state: servo on (1.0), set voltage (V), targets (µm), present probe noise (pose units)
SERVO, VSET, TARGETS, PROBE_NOISE = 21, 24, 27, 30
SCRATCH = 33  # 12, inside a call: free extensions u, the next mechanism state, play sums
PLAY_SUM = SCRATCH + 9  # 3: each actuator's sum of its play operators' outputs
PLAY = 45  # 3 x n_ops play operator outputs, row per actuator
AD, BD, SKEW, JG, HESS, TINV = 0, 36, 54, 63, 72, 99  # constants: 6x6, 6x3, 3x3, 3x3, 3x3x3, 3x3
KAPPA, SPAN, SENSOR_UM, STRAIN_UM, NOPS = 108, 109, 110, 113, 114  # scalars, 3 probe sigmas
ZIG_K, ZIG_W, ZIG_F = 115, 371, 627  # 256 each: the ziggurat's tables (``ziggurat_tables``)
PARS_AT = 883  # len(PARS) scalars, then the n_ops play thresholds (V)
THRESH = PARS_AT + len(PARS)
# readings vector: true pose, true tip, probe pose (true + noise), gauge, volts, servo on
R_TRUE, R_TIP, R_SENSOR, R_GAUGE, R_VOLTS, R_SERVO, N_READ = 0, 3, 6, 9, 12, 15, 18


# --- the noise: SplitMix64 (Steele, Lea & Flood 2014) and the ziggurat (Marsaglia & Tsang
# 2000, 256 layers, 52-bit mantissa as in numpy); rng[0] is the gauges' stream, rng[1] the
# probes'. uint64 arithmetic wraps, as SplitMix64 needs; constants typed so numba keeps it.
STRAIN_STREAM, PROBE_STREAM = 0, 1
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1, _MIX2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)
_U1, _U11 = np.uint64(1), np.uint64(11)
_U27, _U30, _U31 = np.uint64(27), np.uint64(30), np.uint64(31)
_LOW52 = (1 << 52) - 1
_ZIG_R = 3.6541528853610088  # right edge of the base layer
_ZIG_V = 4.92867323399e-3  # area of each layer
_TWO_M53 = 2.0**-53


@functools.cache
def ziggurat_tables() -> FloatArray:
    """k (acceptance bounds, integers below 2^52), w (widths per unit) and f (densities)
    of the 256 layers, concatenated (read-only): Marsaglia & Tsang's construction."""
    m = 2.0**52
    k, w, f = np.zeros(256), np.zeros(256), np.zeros(256)
    de = te = _ZIG_R
    q = _ZIG_V / math.exp(-0.5 * de * de)
    k[0], k[1] = math.floor(de / q * m), 0.0
    w[0], w[255] = q / m, de / m
    f[0], f[255] = 1.0, math.exp(-0.5 * de * de)
    for i in range(254, 0, -1):
        de = math.sqrt(-2.0 * math.log(_ZIG_V / de + math.exp(-0.5 * de * de)))
        k[i + 1] = math.floor(de / te * m)
        te = de
        f[i], w[i] = math.exp(-0.5 * de * de), de / m
    tables = np.concatenate([k, w, f])
    tables.setflags(write=False)
    return tables


def _mix(z: np.uint64) -> np.uint64:
    """SplitMix64's output function of a state."""
    z = (z ^ (z >> _U30)) * _MIX1
    z = (z ^ (z >> _U27)) * _MIX2
    return z ^ (z >> _U31)


def _unit(u: np.uint64) -> float:
    """Uniform on [0, 1) from the top 53 bits."""
    return float(np.int64(u >> _U11)) * _TWO_M53


def _normal(rng: NDArray[np.uint64], i: int, c: FloatArray) -> float:
    """One standard normal deviate from stream i (``_normal_from`` on rng[i])."""
    z, x = _normal_from(rng[i], c)
    rng[i] = z
    return x


def _normal_from(z: np.uint64, c: FloatArray) -> tuple[np.uint64, float]:
    """One standard normal deviate from a SplitMix64 state z (the ziggurat, tables in c):
    (the state after it, the deviate). The state passes in a register, not through the
    stream's array: in the servo loop that is a load and a store less per draw.

    The draw's top 63 bits as an int64 (numba's uint64 arithmetic and conversions run
    eight times slower): layer in bits 0-7, sign in bit 8, a 52-bit position above. One
    exit and a done flag, no return inside the loops: that shape compiles to ~3 ns a
    draw, the same logic with early returns to ~25 ns."""
    out = 0.0
    done = False
    while not done:
        z += _GOLDEN
        b = np.int64(_mix(z) >> _U1)
        idx = b & 0xFF
        rabs = (b >> 9) & _LOW52
        # the sign as a factor, not a branch: a coin flip mispredicts half the time
        x: float = rabs * c[ZIG_W + idx] * (1.0 - 2.0 * ((b >> 8) & 1))
        if rabs < c[ZIG_K + idx]:  # inside the layer's rectangle: 99 % of draws
            out, done = x, True
        elif idx == 0:  # the tail beyond r, by Marsaglia's exponential method
            xx = 0.0
            while True:
                z += _GOLDEN
                xx = -math.log1p(-_unit(_mix(z))) / _ZIG_R
                z += _GOLDEN
                yy = -math.log1p(-_unit(_mix(z)))
                if yy + yy > xx * xx:
                    break
            out, done = (-(_ZIG_R + xx) if x < 0.0 else _ZIG_R + xx), True
        else:  # the wedge: accept under the density
            f0 = c[ZIG_F + idx]
            z += _GOLDEN
            if (c[ZIG_F + idx - 1] - f0) * _unit(_mix(z)) + f0 < math.exp(-0.5 * x * x):
                out, done = x, True
    return z, out


def _probe_noise(s: FloatArray, c: FloatArray, rng: NDArray[np.uint64]) -> None:
    """A new noise of the probes' pose reading, c[SENSOR_UM + i] · N(0, 1)."""
    for i in range(3):
        s[PROBE_NOISE + i] = c[SENSOR_UM + i] * _normal(rng, PROBE_STREAM, c)


def _tip_free(s: FloatArray, c: FloatArray) -> None:
    """Free extensions u = d·H(V) (µm) into s[SCRATCH:SCRATCH+3] (Prandtl–Ishlinskii),
    and the play operators' sums behind them into s[PLAY_SUM:+3]."""
    n_ops = int(c[NOPS])
    d, w_lin, w_play = c[PARS_AT + 7], c[PARS_AT + 5], c[PARS_AT + 6]
    for i in range(3):
        acc = 0.0
        for j in range(n_ops):
            acc += s[PLAY + n_ops * i + j]
        s[PLAY_SUM + i] = acc
        s[SCRATCH + i] = d * (w_lin * s[VOLTS + i] + w_play * acc / n_ops)


def _servo_steps(
    n_steps: int, s: FloatArray, c: FloatArray, rng: NDArray[np.uint64], noise: FloatArray
) -> None:
    """Advance the packed plant n_steps servo periods in place (steps 1-5 above).

    The gauge noise of step k, actuator i is c[STRAIN_UM] times a unit normal draw from
    the gauges' stream, or noise[3k + i] when ``noise`` is given (the tests' reference).

    The play operators move as a prefix: with ascending thresholds r_j, any history keeps
    z_j + r_j non-decreasing and z_j - r_j non-increasing in j (|z_j - z_k| <= |r_j - r_k|),
    so a voltage that pushes operator j pushes every one below it, and one that leaves the
    first in its band leaves all. Clamping operators in order until one stays is the
    same as clamping all; at rest it is one comparison per actuator instead of n_ops.

    One function on purpose (longer than the house's 40 lines): split into per-actuator
    helpers, numba ran it at half the speed.
    """
    p = PARS_AT
    kp, ki_ts, vmin, vmax, slew = c[p], c[p + 1], c[p + 2], c[p + 3], c[p + 4]
    w_lin, w_play, d, a, b = c[p + 5], c[p + 6], c[p + 7], c[p + 8], c[p + 9]
    l0, span = c[p + 13], c[p + 14]
    nb0, nb1, nb2, na1, na2 = c[p + 15], c[p + 16], c[p + 17], c[p + 18], c[p + 19]
    sigma = c[STRAIN_UM]
    n_ops = int(c[NOPS])
    u, nxt = SCRATCH, SCRATCH + 3
    given = noise.shape[0] > 0
    th0 = c[THRESH]
    z_rng = rng[STRAIN_STREAM]
    _tip_free(s, c)
    for k in range(n_steps):
        for i in range(3):
            tip = a * s[u + i] + b * s[X + i]  # 1. gauge sample
            r = (tip - l0) / span
            if given:
                z = noise[3 * k + i]
            else:
                z_rng, z = _normal_from(z_rng, c)
            g = tip + c[p + 10 + i] * span * (r * r - 0.75 * r) + sigma * z
            s[GAUGE + i] = g
            if s[SERVO + i] > 0.5:  # 2. PI servo, conditional integration
                err = s[TARGETS + i] - g
                trial = s[INTEG + i] + ki_ts * err
                vc = trial + kp * err
                if not ((vc > vmax and err > 0.0) or (vc < vmin and err < 0.0)):
                    s[INTEG + i] = trial
                pi = s[INTEG + i] + kp * err
                vc = nb0 * pi + s[NOTCH + 2 * i]  # notch, direct form II transposed
                s[NOTCH + 2 * i] = nb1 * pi - na1 * vc + s[NOTCH + 2 * i + 1]
                s[NOTCH + 2 * i + 1] = nb2 * pi - na2 * vc
                vc = min(max(vc, vmin), vmax)
            else:
                vc = min(max(s[VSET + i], vmin), vmax)
            v = s[VOLTS + i]
            v = min(max(v + min(max(vc - v, -slew), slew), vmin), vmax)  # 3. slew, clip
            s[VOLTS + i] = v
            row = PLAY + n_ops * i  # 4. play operators, the moving prefix
            z0 = s[row]
            if z0 < v - th0 or z0 > v + th0:
                for j in range(n_ops):
                    th = c[THRESH + j]
                    old = s[row + j]
                    z = max(v - th, min(v + th, old))
                    if z == old:
                        break
                    s[row + j] = z
                acc = 0.0
                for j in range(n_ops):
                    acc += s[row + j]
                s[PLAY_SUM + i] = acc
            s[u + i] = d * (w_lin * v + w_play * s[PLAY_SUM + i] / n_ops)
        for r6 in range(6):  # 5. exact ZOH of the mechanism
            acc = 0.0
            for j in range(6):
                acc += c[AD + 6 * r6 + j] * s[X + j]
            for j in range(3):
                acc += c[BD + 3 * r6 + j] * s[u + j]
            s[nxt + r6] = acc
        for r6 in range(6):
            s[X + r6] = s[nxt + r6]
    rng[STRAIN_STREAM] = z_rng


def _true_pose(s: FloatArray, c: FloatArray, out: FloatArray, o: int) -> None:
    """``mechanics.pose_from_lever`` of the state into out[o:o+3]: v = S q through the
    exact geometry to second order, γ reduced by κ (l₁l₂ + l₂l₃ + l₃l₁)/S², l = T⁻¹ q."""
    q0, q1, q2 = s[X], s[X + 1], s[X + 2]
    v0 = c[SKEW] * q0 + c[SKEW + 1] * q1 + c[SKEW + 2] * q2
    v1 = c[SKEW + 3] * q0 + c[SKEW + 4] * q1 + c[SKEW + 5] * q2
    v2 = c[SKEW + 6] * q0 + c[SKEW + 7] * q1 + c[SKEW + 8] * q2
    for k in range(3):
        h = HESS + 9 * k
        acc = c[JG + 3 * k] * v0 + c[JG + 3 * k + 1] * v1 + c[JG + 3 * k + 2] * v2
        acc += 0.5 * (
            v0 * (c[h] * v0 + c[h + 1] * v1 + c[h + 2] * v2)
            + v1 * (c[h + 3] * v0 + c[h + 4] * v1 + c[h + 5] * v2)
            + v2 * (c[h + 6] * v0 + c[h + 7] * v1 + c[h + 8] * v2)
        )
        out[o + k] = acc
    l0 = c[TINV] * q0 + c[TINV + 1] * q1 + c[TINV + 2] * q2
    l1 = c[TINV + 3] * q0 + c[TINV + 4] * q1 + c[TINV + 5] * q2
    l2 = c[TINV + 6] * q0 + c[TINV + 7] * q1 + c[TINV + 8] * q2
    cross = l0 * l1 + l1 * l2 + l2 * l0
    out[o + 2] *= 1.0 - c[KAPPA] * cross / (c[SPAN] * c[SPAN])


def _readings_packed(s: FloatArray, c: FloatArray, out: FloatArray) -> None:
    """The readings vector (``R_*``) of a packed state: no time passes, nothing drawn."""
    _true_pose(s, c, out, R_TRUE)
    _tip_free(s, c)
    a, b = c[PARS_AT + 8], c[PARS_AT + 9]
    for i in range(3):
        out[R_TIP + i] = a * s[SCRATCH + i] + b * s[X + i]  # true tip l = a u + b q
        out[R_SENSOR + i] = out[R_TRUE + i] + s[PROBE_NOISE + i]
        out[R_GAUGE + i] = s[GAUGE + i]
        out[R_VOLTS + i] = s[VOLTS + i]
        out[R_SERVO + i] = s[SERVO + i]


def _advance_packed(
    n_steps: int,
    s: FloatArray,
    c: FloatArray,
    rng: NDArray[np.uint64],
    out: FloatArray,
    t0: float,
    t1: float,
    t2: float,
) -> None:
    """One outer tick of the plant in one call: hold the targets t0-t2 (µm, checked and
    clipped by the caller), run n_steps servo periods, then (if any) draw the probes' new
    noise, then write the readings (``R_*``) into out."""
    s[TARGETS], s[TARGETS + 1], s[TARGETS + 2] = t0, t1, t2
    if n_steps > 0:
        _servo_steps(n_steps, s, c, rng, s[0:0])
        _probe_noise(s, c, rng)
    _readings_packed(s, c, out)


# --- the closed loop: the control law (``sim.control_law``, compiled here) and the plant ---
_law_step = control_law.control_law_step
# numba caches a function by its own file and bytecode only: the fused loop inlines the
# control law from another file, so a digest of that file rides in its closure, and
# numba's cache key (which hashes closure contents) changes with the law's source. The
# interpreted closures carry a placeholder; ``_jit`` makes them again with the digest.
_INTERPRETED = "interpreted"


def _make_loop_run(law_digest: str) -> Callable[..., None]:
    def _loop_run_scalar(
        n_ticks: int,
        steps: int,
        dt: float,
        law: tuple[FloatArray, FloatArray, FloatArray],
        s: FloatArray,
        c: FloatArray,
        rng: NDArray[np.uint64],
    ) -> None:
        """n_ticks outer periods: control law, then ``steps`` servo periods, then the probes
        read the pose. law = (state, config, output) vectors of ``sim.control_law``;
        s, c the packed plant, rng its noise streams."""
        if len(law_digest) == 0:  # never: the digest is here for numba's cache key
            return
        st, cfg, out = law
        gauge = s[GAUGE:SERVO]
        sensor = np.empty(3)
        _true_pose(s, c, sensor, 0)
        for i in range(3):
            sensor[i] += s[PROBE_NOISE + i]
        for _tick in range(n_ticks):
            _law_step(st, cfg, gauge, sensor, True, dt, out)
            for i in range(3):
                s[TARGETS + i] = out[i]
            _servo_steps(steps, s, c, rng, s[0:0])
            _probe_noise(s, c, rng)
            _true_pose(s, c, sensor, 0)
            for i in range(3):
                sensor[i] += s[PROBE_NOISE + i]

    return _loop_run_scalar


_loop_run_scalar = _make_loop_run(_INTERPRETED)


def _make_law_update(law_digest: str) -> Callable[..., None]:
    def _law_update(
        st: FloatArray,
        cfg: FloatArray,
        out: FloatArray,
        g0: float,
        g1: float,
        g2: float,
        has_sensor: bool,
        p0: float,
        p1: float,
        p2: float,
        dt: float,
    ) -> None:
        """``control_law_step`` with the readings as scalars: ``Controller.update``'s
        compiled path (floats unbox in nanoseconds, a tuple into an array in a µs)."""
        if len(law_digest) == 0:  # never: the digest is here for numba's cache key
            return
        strain = np.empty(3)
        sensor = np.empty(3)
        strain[0], strain[1], strain[2] = g0, g1, g2
        sensor[0], sensor[1], sensor[2] = p0, p1, p2
        _law_step(st, cfg, strain, sensor, has_sensor, dt, out)

    return _law_update


_law_update = _make_law_update(_INTERPRETED)


def _servo_run_scalar(
    servo: Callable[..., None],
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
    """``servo`` (a bound ``_servo_steps``) on separate arrays, in place, with the gauge
    noise as an (n_steps, 3) array in µm: the form of ``reference.servo_run_reference``."""
    n_ops = thresholds_v.shape[0]
    s = np.zeros(PLAY + 3 * n_ops)
    c = np.zeros(THRESH + n_ops)
    parts = ((X, x), (VOLTS, volts), (INTEG, integ), (NOTCH, notch), (GAUGE, gauge))
    for at, a in (*parts, (SERVO, servo_on), (VSET, voltage_set_v), (TARGETS, targets_um)):
        s[at : at + a.size] = a.ravel()
    s[PLAY:] = play.ravel()
    c[AD:BD], c[BD:SKEW] = ad.ravel(), bd.ravel()
    c[STRAIN_UM], c[NOPS] = 1.0, n_ops
    c[PARS_AT:THRESH], c[THRESH:] = pars, thresholds_v
    noise = np.ascontiguousarray(noise_um, dtype=np.float64).ravel()
    servo(n_steps, s, c, np.zeros(2, dtype=np.uint64), noise)
    for at, a in parts:
        a[...] = s[at : at + a.size].reshape(a.shape)
    play[...] = s[PLAY:].reshape(play.shape)


# ======================================================================================
# --- the server's per-tick path (``server.stage_process.loop``): probes and the law on one
# vector ---
# ``ControlLoop.step`` keeps one tick's numbers in one float64 vector; these write into it
# at offsets, so a tick builds no Python objects. The probe model's reference is
# ``sim.probes`` (scalar Python): the same arithmetic in the same order, compiled without
# fastmath (``_EXACT``), so a compiled reading equals it to the last bit.
# A probe set crosses as one vector (``ProbeGeometry.packed``, then ``ProbeErrors.packed``
# for a simulated one): per probe its target point p, direction n and face q (µm, 6
# values), the rest Jacobian's inverse (9, row-major), the stand-offs (3); then the
# errors: noise (3), common noise (1), scale (3), offset (3), all µm or relative.
PG_RAYS, PG_INV, PG_GAPS, PG_N = 0, 18, 27, 30
PE_NOISE, PE_COMMON, PE_SCALE, PE_OFFSET, PE_N = 30, 33, 34, 37, 40
N_PROBE_Z = 4  # unit normal deviates per probe reading: the shared one, then one per probe
R_PROBE = N_READ  # ``sim_exchange`` writes the three raw gaps after the readings
_PROBE_URAD = 1e-6
_PROBE_NEWTON_STEPS = 6  # as ``sim.probes``: at most; each step gains ~γ (1e-3)
_PROBE_CONVERGED_UM = 1e-9
_O_ONT, _N_OUT = control_law.O_ONT, control_law.N_OUT


def _probe_gap(pg: FloatArray, i: int, c: float, s: float, x: float, y: float) -> float:
    """Probe i's exact gap (µm): its ray against the target plane rotated by (c, s) = (cos γ,
    sin γ) and shifted by (x, y) µm (``ProbeGeometry._gaps``)."""
    k = PG_RAYS + 6 * i
    px, py, nx, ny, qx, qy = pg[k], pg[k + 1], pg[k + 2], pg[k + 3], pg[k + 4], pg[k + 5]
    n2x, n2y = c * nx - s * ny, s * nx + c * ny  # target normal, rotated
    p2x, p2y = c * px - s * py + x - qx, s * px + c * py + y - qy
    gap: float = (n2x * p2x + n2y * p2y) / (n2x * nx + n2y * ny)
    return gap


def _probe_gaps(pg: FloatArray, v: FloatArray, pose_at: int, out_at: int) -> None:
    """Exact gaps (µm) at the pose v[pose_at:+3] (x µm, y µm, γ µrad) into v[out_at:+3]."""
    g = v[pose_at + 2] * _PROBE_URAD
    c, s = math.cos(g), math.sin(g)
    x, y = v[pose_at], v[pose_at + 1]
    for i in range(3):
        v[out_at + i] = _probe_gap(pg, i, c, s, x, y)


def _probe_read(pc: FloatArray, z: FloatArray, zi: int, v: FloatArray, pose_at: int,
                out_at: int) -> None:  # fmt: skip
    """Raw gaps (µm) a real probe set reports at the true pose v[pose_at:+3], with noise,
    scale and offset errors (``ProbeErrors.read``); z[zi:zi+4] are its unit normal draws."""
    _probe_gaps(pc, v, pose_at, out_at)
    common = pc[PE_COMMON] * z[zi]
    for i in range(3):
        g0, e = pc[PG_GAPS + i], v[out_at + i]
        read = g0 + (1.0 + pc[PE_SCALE + i]) * (e - g0) + pc[PE_OFFSET + i]
        if i == 0:
            v[out_at] = read + pc[PE_NOISE] * z[zi + 1]
        else:
            v[out_at + i] = read + (pc[PE_NOISE + i] * z[zi + 1 + i] + common)


def _probe_solve(pg: FloatArray, r0: float, r1: float, r2: float) -> tuple[float, float, float]:
    """A⁻¹ r: the pose change that changes the gaps by r at rest."""
    a = PG_INV
    return (
        pg[a] * r0 + pg[a + 1] * r1 + pg[a + 2] * r2,
        pg[a + 3] * r0 + pg[a + 4] * r1 + pg[a + 5] * r2,
        pg[a + 6] * r0 + pg[a + 7] * r1 + pg[a + 8] * r2,
    )


def _probe_pose(pg: FloatArray, v: FloatArray, gaps_at: int, pose_at: int) -> int:
    """The pose whose exact gaps are v[gaps_at:+3] into v[pose_at:+3]: quasi-Newton from
    the linear solution (``ProbeGeometry.pose_from_probes``). Returns 1, writing nothing,
    when a gap is not finite; else 0."""
    d0, d1, d2 = v[gaps_at], v[gaps_at + 1], v[gaps_at + 2]
    if not (math.isfinite(d0) and math.isfinite(d1) and math.isfinite(d2)):
        return 1
    x, y, gam = _probe_solve(pg, d0 - pg[PG_GAPS], d1 - pg[PG_GAPS + 1], d2 - pg[PG_GAPS + 2])
    for _ in range(_PROBE_NEWTON_STEPS):
        g = gam * _PROBE_URAD
        c, s = math.cos(g), math.sin(g)
        e0, e1 = _probe_gap(pg, 0, c, s, x, y), _probe_gap(pg, 1, c, s, x, y)
        e2 = _probe_gap(pg, 2, c, s, x, y)
        dx, dy, dg = _probe_solve(pg, e0 - d0, e1 - d1, e2 - d2)
        x, y, gam = x - dx, y - dy, gam - dg
        if (
            abs(dx) < _PROBE_CONVERGED_UM
            and abs(dy) < _PROBE_CONVERGED_UM
            and abs(dg) < _PROBE_CONVERGED_UM
        ):
            break
    v[pose_at], v[pose_at + 1], v[pose_at + 2] = x, y, gam
    return 0


def _sim_exchange(
    n_steps: int,
    s: FloatArray,
    c: FloatArray,
    rng: NDArray[np.uint64],
    out: FloatArray,
    tg: FloatArray,
    lo: float,
    hi: float,
    tol: float,
    pz: FloatArray,
    zi: int,
) -> int:
    """The simulated stage's exchange in one call: the targets tg[0:3] (µm) checked
    against the stroke [lo, hi] give or take tol and clipped to it (``SimulatedStage.
    _checked_targets``: 1 is returned, nothing done, when one is outside or not finite),
    then ``_advance_packed``, then the probe set pz[:PE_N] reads the new true pose, with
    the unit normals pz[zi:zi+4]: its raw gaps into out[R_PROBE:R_PROBE+3]. Returns 0."""
    t0, t1, t2 = tg[0], tg[1], tg[2]
    a, b = lo - tol, hi + tol
    if not (a <= t0 <= b and a <= t1 <= b and a <= t2 <= b):  # False for NaN too
        return 1
    t0, t1, t2 = min(max(t0, lo), hi), min(max(t1, lo), hi), min(max(t2, lo), hi)
    _advance_packed(n_steps, s, c, rng, out, t0, t1, t2)
    _probe_read(pz, pz, zi, out, R_TRUE, R_PROBE)
    return 0


def _make_law_tick(law_digest: str) -> Callable[..., float]:
    def _law_tick(
        st: FloatArray,
        cfg: FloatArray,
        v: FloatArray,
        strain_at: int,
        sensor_at: int,
        has_sensor: bool,
        dt: float,
        out_at: int,
    ) -> float:
        """``control_law_step`` on views of v: the gauges at strain_at, the probes' pose at
        sensor_at, the output (``O_*``) at out_at and after it the on-target flag of all
        three axes (1.0 / 0.0), which it returns."""
        if len(law_digest) == 0:  # never: the digest is here for numba's cache key
            return 0.0
        o = v[out_at : out_at + _N_OUT]
        strain, sensor = v[strain_at : strain_at + 3], v[sensor_at : sensor_at + 3]
        _law_step(st, cfg, strain, sensor, has_sensor, dt, o)
        ont = 1.0 if o[_O_ONT] > 0.5 and o[_O_ONT + 1] > 0.5 and o[_O_ONT + 2] > 0.5 else 0.0
        v[out_at + _N_OUT] = ont
        return ont

    return _law_tick


_law_tick = _make_law_tick(_INTERPRETED)
# ======================================================================================


_V, _R = "float64[::1]", "uint64[::1]"
# The entry points called from Python and their types, for the ahead-of-time compiler.
SIGNATURES = {
    "_servo_steps": f"void(int64, {_V}, {_V}, {_R}, {_V})",
    "_probe_noise": f"void({_V}, {_V}, {_R})",
    "_readings_packed": f"void({_V}, {_V}, {_V})",
    "_advance_packed": f"void(int64, {_V}, {_V}, {_R}, {_V}, float64, float64, float64)",
    "_loop_run_scalar": f"void(int64, int64, float64, UniTuple({_V}, 3), {_V}, {_V}, {_R})",
    "_law_update": (
        f"void({_V}, {_V}, {_V}, float64, float64, float64, boolean,"
        " float64, float64, float64, float64)"
    ),
    "_law_step": f"void({_V}, {_V}, {_V}, {_V}, boolean, float64, {_V})",
    # the server's per-tick path
    "_probe_gaps": f"void({_V}, {_V}, int64, int64)",
    "_probe_read": f"void({_V}, {_V}, int64, {_V}, int64, int64)",
    "_probe_pose": f"int64({_V}, {_V}, int64, int64)",
    "_sim_exchange": (
        f"int64(int64, {_V}, {_V}, {_R}, {_V}, {_V}, float64, float64, float64, {_V}, int64)"
    ),
    "_law_tick": f"float64({_V}, {_V}, {_V}, int64, int64, boolean, float64, int64)",
}
