"""The end-effector control law: one source for the server's tick and the compiled kernel.

``control_law_step`` is plain Python over float sequences (no numba here).
``sim.plant.kernel`` compiles the very same function (ahead of time or with ``numba.njit``)
for the fused kernel, and binding it (``sim.plant.bind``) registers it here
(``use_compiled``); ``Controller.update`` then
calls the compiled one on float64 arrays, and the interpreted one on Python lists in a
process that never loads the simulator. State, configuration and
output are flat vectors whose layouts are the ``S_*``, ``C_*`` and ``O_*`` offsets below;
``sim.controller`` owns the state and builds the configuration.

One update at the outer rate, per DOF (x µm, y µm, γ µrad):

1. **Shaped reference** r(t): a quintic from the present reference (position, velocity,
   acceleration) to the setpoint with zero velocity and acceleration at the end, so the
   jerk is bounded (``plan_move``, done when the setpoint changes).
2. **Model error estimate** ê of (probe pose − J·gauge), the error of the Jacobian
   feed-forward at the present point: a scalar Kalman filter. Its process noise grows
   with the stage's motion (the model error is a function of the position; each DOF
   counts every actuator's motion through its row of J, so a move in x alone makes y and
   γ relearn too), and so does its reading noise: while the stage moves, gauge and
   probes disagree by the flexure's dynamic deflection and their sampling skew. So it
   keeps the last point's error during a move, learns the new one as soon as the stage
   stops, and then averages the probes.
3. **Correction** c → −ê at ``ki_per_s`` (closed loop); held in open loop. Nothing
   integrates the pose error itself, so nothing winds up when an actuator saturates.
4. **Feed-forward** targets = clip(J⁻¹ (r + c)) (Figure 6's inverse Jacobian).
5. **On target** per DOF (as GCS's ONT?): the move has finished, |setpoint − p̂| is within
   the tolerance (GCS 0x07000900) for the settling window (0x07000901), with p̂ = J·gauge
   (+ ê in closed loop, a complementary estimate: gauge-fast, probe-accurate; − c in open
   loop, the correction held since a closed → open switch, zero after any open-loop
   move) and, in closed loop, ê known to a third of the tolerance.

**Streamed reference** (a scan path, ``S_STREAM`` set): instead of the quintic, r(t) is
given every update with its velocity ṙ and acceleration r̈ (``S_SPOS`` … ``S_SACC``,
written by ``sim.controller.Controller.stream``), and the feed-forward inverts the
servo's lag to second order: targets = clip(J⁻¹ (r + m₁ ṙ + m₂ r̈ + c)), where
1 + m₁ s + m₂ s² is the low-frequency series of the inverse of the servo's transfer
function (``S_FF1``, ``S_FF2``; zero: no feed-forward). The stage counts as moving, so
nothing is on target until the stream ends. The estimate (step 2) discounts a reading by
the change of the motion since the last update instead of the motion itself: along a
streamed path the stage moves smoothly, and what makes gauge and probes disagree is
how fast the motion changes (turnarounds, the flexure ringing), while a point-to-point
move is all change. The correction (step 3) eases at its own rate during a stream
(``S_KI``): along a path the model error changes all the time, and the correction's lag
becomes tracking error. With ``S_STREAM`` clear every operation above is the one it was, so
point-to-point moves are unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Callable, MutableSequence, Sequence
from typing import TypeAlias

import numpy as np
from numpy.typing import NDArray

# Python lists in the server's tick, float64 arrays in the compiled kernel.
Vector: TypeAlias = Sequence[float] | NDArray[np.float64]
MutableVector: TypeAlias = MutableSequence[float] | NDArray[np.float64]

# --- configuration vector (built by ``sim.controller.ControllerConfig.law_vector``) ---
C_J = 0  # 9: Jacobian, row-major (x, y, γ rows; PZT1..3 columns)
C_JINV = 9  # 9: its inverse
C_LO, C_HI = 18, 19  # stroke, µm
C_TOL = 20  # 3: on-target tolerance (µm, µm, µrad)
C_WINDOW = 23  # settling window, s
C_R = 24  # 3: variance of one probe reading
C_Q = 27  # 3: process-noise floor of the model error per update
C_DRIFT = 30  # (model error per unit of motion)²
C_KI = 31  # rate of the correction, 1/s
C_BLUR = 32  # (reading error per unit of motion in one update)²
N_CONFIG = 33
# --- state vector (owned by ``sim.controller.Controller``) ---
S_P0 = 0  # 3: reference at the start of the move
S_V0 = 3  # 3: its velocity (per s)
S_A0 = 6  # 3: half its acceleration
S_C3, S_C4, S_C5 = 9, 12, 15  # 3 each: the quintic's higher coefficients
S_GOAL = 18  # 3: the setpoint
S_T = 21  # duration of the move, s
S_TAU = 22  # time since the move started, s
S_EST = 23  # 3: model error estimate ê
S_VAR = 26  # 3: its variance
S_CORR = 29  # 3: correction c
S_PREV = 32  # 3: J·gauge at the previous update
S_WIN = 35  # 3: time inside the tolerance
S_CLOSED = 38  # 1.0 with the end-effector loop closed
# streamed reference, after the point-to-point layout (which it leaves as it was)
S_STREAM = 39  # 1.0 while the reference is streamed
S_SPOS = 40  # 3: the streamed reference r
S_SVEL = 43  # 3: its velocity ṙ (per s)
S_SACC = 46  # 3: its acceleration r̈ (per s²)
S_FF1 = 49  # 3: m₁, the feed-forward's gain on ṙ (s)
S_FF2 = 52  # 3: m₂, its gain on r̈ (s²)
S_MOVED = 55  # 3: the last update's motion as each DOF sees it (written in every mode)
S_KI = 58  # the correction's rate during the stream, 1/s
N_STATE = 59
# --- output vector ---
O_TARGETS = 0  # 3: actuator targets, µm
O_REF = 3  # 3: shaped reference pose
O_POSE = 6  # 3: filtered pose estimate p̂
O_ONT = 9  # 3: on target (1.0 / 0.0)
O_SAT = 12  # 3: target clipped at the stroke
O_CORR = 15  # 3: correction c
N_OUT = 18

# ``control_law_step`` compiled by ``sim.plant.kernel`` with scalar readings, registered
# by ``sim.plant.bind`` (``use_compiled``): (state, config, out, g0, g1, g2, has_sensor, p0,
# p1, p2, dt_s), all vectors float64 arrays. None until then, and in a process that never
# binds the simulator (a hardware stage process), which runs the interpreted function.
CompiledStep: TypeAlias = Callable[..., None]
compiled_step: CompiledStep | None = None


def use_compiled(step: CompiledStep | None) -> None:
    """Register (or, with None, withdraw) the compiled form of ``control_law_step``."""
    global compiled_step
    compiled_step = step


VAR_UNKNOWN = 1e6  # variance of an estimate with no reading yet (µm², µrad²)
_SAT_UM = 1e-9  # clipping by less is rounding at a limit one asked for
_EPS_S = 1e-12


def control_law_step(
    st: MutableVector,
    cfg: Vector,
    strain_um: Vector,
    sensor_pose: Vector,
    has_sensor: bool,
    dt_s: float,
    out: MutableVector,
) -> None:
    """One update of dt_s (s): ``st`` and ``out`` in place; see the module docstring.

    One function on purpose (longer than the house's 40 lines): numba compiles it as it
    stands, and the interpreter pays for every call in the server's 1 kHz tick.
    """
    t = st[S_TAU] + dt_s
    st[S_TAU] = t
    dur = st[S_T]
    s = min(t, dur)
    streaming = st[S_STREAM] > 0.5
    moving = t < dur - _EPS_S or streaming
    closed = st[S_CLOSED] > 0.5 and has_sensor
    alpha = min(1.0, (st[S_KI] if streaming else cfg[C_KI]) * dt_s)
    g0, g1, g2 = strain_um[0], strain_um[1], strain_um[2]
    # The actuators' motion since the last update, d = J⁻¹ Δ(J·gauge): it changes every
    # DOF's model error (each gauge curve enters all three rows), not only the DOF moved.
    m0 = cfg[C_J] * g0 + cfg[C_J + 1] * g1 + cfg[C_J + 2] * g2
    m1 = cfg[C_J + 3] * g0 + cfg[C_J + 4] * g1 + cfg[C_J + 5] * g2
    m2 = cfg[C_J + 6] * g0 + cfg[C_J + 7] * g1 + cfg[C_J + 8] * g2
    dm0, dm1, dm2 = m0 - st[S_PREV], m1 - st[S_PREV + 1], m2 - st[S_PREV + 2]
    st[S_PREV], st[S_PREV + 1], st[S_PREV + 2] = m0, m1, m2
    d0 = cfg[C_JINV] * dm0 + cfg[C_JINV + 1] * dm1 + cfg[C_JINV + 2] * dm2
    d1 = cfg[C_JINV + 3] * dm0 + cfg[C_JINV + 4] * dm1 + cfg[C_JINV + 5] * dm2
    d2 = cfg[C_JINV + 6] * dm0 + cfg[C_JINV + 7] * dm1 + cfg[C_JINV + 8] * dm2
    for i in range(3):
        if streaming:
            r = st[S_SPOS + i]
        else:
            r = st[S_P0 + i] + s * (
                st[S_V0 + i]
                + s * (st[S_A0 + i] + s * (st[S_C3 + i] + s * (st[S_C4 + i] + s * st[S_C5 + i])))
            )
        m = m0 if i == 0 else (m1 if i == 1 else m2)
        # Motion as DOF i sees it, its row's terms without their cancellation: a pure x
        # move shifts y's model error too, though J·gauge in y stays put.
        jr = C_J + 3 * i
        moved = abs(cfg[jr] * d0) + abs(cfg[jr + 1] * d1) + abs(cfg[jr + 2] * d2)
        var = st[S_VAR + i] + cfg[C_Q + i] + cfg[C_DRIFT] * moved * moved
        est = st[S_EST + i]
        blur = moved
        if streaming:  # a smooth path: only a change of the motion blurs the readings
            blur = moved - st[S_MOVED + i]
        st[S_MOVED + i] = moved
        if has_sensor:  # Kalman update of the model error with this probe reading
            k = var / (var + cfg[C_R + i] + cfg[C_BLUR] * blur * blur)
            est += k * (sensor_pose[i] - m - est)
            var *= 1.0 - k
            st[S_EST + i] = est
        st[S_VAR + i] = var
        c = st[S_CORR + i]
        if closed:
            c -= alpha * (est + c)
            st[S_CORR + i] = c
        # Open loop: J·gauge less a correction still held from the closed loop (c ≈ −ê,
        # learnt at this very point), so pose, error and on-target agree with the command.
        pose = m + est if closed else m - c
        tol = cfg[C_TOL + i]
        inside = (not moving) and abs(st[S_GOAL + i] - pose) <= tol
        if closed:
            inside = inside and 9.0 * var <= tol * tol
        win = st[S_WIN + i] + dt_s if inside else 0.0
        st[S_WIN + i] = win
        out[O_ONT + i] = 1.0 if inside and win >= cfg[C_WINDOW] - _EPS_S else 0.0
        out[O_REF + i] = r
        out[O_POSE + i] = pose
        out[O_CORR + i] = c
    c0 = out[O_REF] + out[O_CORR]
    c1 = out[O_REF + 1] + out[O_CORR + 1]
    c2 = out[O_REF + 2] + out[O_CORR + 2]
    if streaming:  # the servo's lag inverted to second order: r + m₁ ṙ + m₂ r̈
        c0 += st[S_FF1] * st[S_SVEL] + st[S_FF2] * st[S_SACC]
        c1 += st[S_FF1 + 1] * st[S_SVEL + 1] + st[S_FF2 + 1] * st[S_SACC + 1]
        c2 += st[S_FF1 + 2] * st[S_SVEL + 2] + st[S_FF2 + 2] * st[S_SACC + 2]
    lo, hi = cfg[C_LO], cfg[C_HI]
    for i in range(3):
        raw = cfg[C_JINV + 3 * i] * c0 + cfg[C_JINV + 3 * i + 1] * c1 + cfg[C_JINV + 3 * i + 2] * c2
        target = min(max(raw, lo), hi)
        out[O_TARGETS + i] = target
        out[O_SAT + i] = 1.0 if abs(target - raw) > _SAT_UM else 0.0


def reference_state(st: Vector, i: int) -> tuple[float, float, float]:
    """Position, velocity and acceleration of DOF i's reference now: the shaped one, or
    the streamed one while a stream runs."""
    if st[S_STREAM] > 0.5:
        return st[S_SPOS + i], st[S_SVEL + i], st[S_SACC + i]
    s = min(st[S_TAU], st[S_T])
    a0, v0, p0 = st[S_A0 + i], st[S_V0 + i], st[S_P0 + i]
    c3, c4, c5 = st[S_C3 + i], st[S_C4 + i], st[S_C5 + i]
    pos = p0 + s * (v0 + s * (a0 + s * (c3 + s * (c4 + s * c5))))
    vel = v0 + s * (2 * a0 + s * (3 * c3 + s * (4 * c4 + s * 5 * c5)))
    acc = 2 * a0 + s * (6 * c3 + s * (12 * c4 + s * 20 * c5))
    return pos, vel, acc


def move_duration_s(
    distance_um: float, t_min_s: float, v_max: float, a_max: float, j_max: float
) -> float:
    """Duration of a rest-to-rest quintic over distance_um (an actuator's) within the
    limits: its peaks are 1.875 D/T (velocity), 5.774 D/T² (acceleration), 60 D/T³ (jerk)."""
    d = abs(distance_um)
    t_jerk = math.pow(60.0 * d / j_max, 1.0 / 3.0)
    return max(t_min_s, 1.875 * d / v_max, math.sqrt(5.7735 * d / a_max), t_jerk)


_SHORTEST_MOVE_S = 1e-9  # a move shorter than a ns is a jump (and T**5 cannot underflow to 0)


def plan_move(
    st: MutableVector, goal: Sequence[float], duration_s: float, offset: Sequence[float]
) -> None:
    """Start a move to ``goal`` over duration_s from the present reference plus ``offset``
    (which the caller takes out of the correction, so the command does not jump). A
    stream running ends here: the move starts from its reference, velocity and acceleration.

    The quintic p0 + v0 s + a0 s²/2 + c3 s³ + c4 s⁴ + c5 s⁵ meets (p, v, a) now and
    (goal, 0, 0) at T: the standard boundary-value solution for c3, c4, c5.
    """
    now = [reference_state(st, i) for i in range(3)]
    T = duration_s
    for i in range(3):
        p, v, a = now[i]
        p += offset[i]
        d = goal[i] - p
        st[S_P0 + i], st[S_V0 + i], st[S_A0 + i] = p, v, 0.5 * a
        if T < _SHORTEST_MOVE_S:  # a jump: the reference is the goal at once
            st[S_P0 + i], st[S_V0 + i], st[S_A0 + i] = goal[i], 0.0, 0.0
            st[S_C3 + i] = st[S_C4 + i] = st[S_C5 + i] = 0.0
        else:
            st[S_C3 + i] = (20 * d - 12 * v * T - 3 * a * T * T) / (2 * T**3)
            st[S_C4 + i] = (-30 * d + 16 * v * T + 3 * a * T * T) / (2 * T**4)
            st[S_C5 + i] = (12 * d - 6 * v * T - a * T * T) / (2 * T**5)
        st[S_GOAL + i] = goal[i]
        st[S_WIN + i] = 0.0
    st[S_T] = max(T, 0.0)
    st[S_TAU] = 0.0
    st[S_STREAM] = 0.0


def initial_state(pose: Sequence[float]) -> list[float]:
    """A controller at rest at ``pose``, open loop, model error not yet seen."""
    st = [0.0] * N_STATE
    for i in range(3):
        st[S_P0 + i] = st[S_GOAL + i] = float(pose[i])
        st[S_VAR + i] = VAR_UNKNOWN
    return st
