"""Frequency response of the inner servo loop (PZT targets → strain gauge and → pose),
from the plant's linearisation, with and without the notch; checked on the kernel.

The loop is the kernel's own servo period (``sim.plant.kernel._servo_steps``) with its
non-linear parts at their small-signal values: the amplifier neither slews nor clips,
the Prandtl–Ishlinskii operators are held (a reversal smaller than their smallest
threshold: free extension per volt d·w_lin), the gauge curve is left out (±2 % slope).
Per period k, state s = (x, u_{k−1}, I, notch):

    g_k = a·u_{k−1} + b·q_k                    gauge on the true tip (a, b: tip_from_*)
    e_k = r_k − g_k,  I_k = I_{k−1} + Ki·T·e_k,  V_k = N(I_k + Kp·e_k)  (N: the biquad)
    u_k = d·w_lin·V_k,  x_{k+1} = A_d x_k + B_d u_k   (the mechanism's exact ZOH)

so the loop is linear and time-invariant in s: its matrices are built by running that
recursion on unit vectors. The response to a target r = J⁻¹·e_dof (the feed-forward's
actuator targets for a unit pose step in one DOF) is read on that DOF of the pose
(pose = J_geo·S·q, the geometry's linear part) and on the gauges mapped by J (J·g).
The gain margin is the factor on the loop gain (the volts-to-extension slope d·w_lin)
at which a closed-loop pole reaches the unit circle: hysteresis moves that slope by
1 + w_play/w_lin = 1.3 when the operators slide.

``kernel_check`` drives the compiled plant (noise off) with a small sinusoidal target
about a mid-stroke point and fits the response at each frequency, to hold the
linearisation to the simulator.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from sim.plant import PlantParams, SimulatedStage
from sim.plant import kernel as k
from sim.plant.mechanics import build_mechanism, modal_frequencies_hz
from sim.types import POSE_FIELDS, FloatArray

_N_S = 18  # loop state: mechanism x (6), u_{k−1}, integrator, notch z1, z2 (3 each)


@dataclass(frozen=True)
class Servo:
    """One inner-servo setting: gains and notch, as ``PlantParams`` carries them."""

    label: str
    kp_v_per_um: float
    ki_v_per_um_s: float
    notch_hz: float  # 0: no notch
    notch_zeta_zero: float = 0.1
    notch_zeta_pole: float = 1.0

    def params(self, base: PlantParams) -> PlantParams:
        return replace(
            base,
            servo_kp_v_per_um=self.kp_v_per_um,
            servo_ki_v_per_um_s=self.ki_v_per_um_s,
            servo_notch_hz=self.notch_hz,
            servo_notch_zeta_zero=self.notch_zeta_zero,
            servo_notch_zeta_pole=self.notch_zeta_pole,
        )


def default_servos(p: PlantParams | None = None) -> tuple[Servo, ...]:
    """The servo now (notched integral), the same integral without the notch, and the
    first servo, a PI (Kp 2 V/µm, Ki 4000 V/(µm s), no notch)."""
    b = p if p is not None else PlantParams()
    now = Servo(
        f"now: Ki {b.servo_ki_v_per_um_s:g}, notch {b.servo_notch_hz:g} Hz",
        b.servo_kp_v_per_um,
        b.servo_ki_v_per_um_s,
        b.servo_notch_hz,
        b.servo_notch_zeta_zero,
        b.servo_notch_zeta_pole,
    )
    bare = Servo(
        f"Ki {b.servo_ki_v_per_um_s:g}, no notch", b.servo_kp_v_per_um, b.servo_ki_v_per_um_s, 0.0
    )
    before = Servo("before: Kp 2, Ki 4000, no notch", 2.0, 4000.0, 0.0)
    return (now, bare, before)


@dataclass(frozen=True)
class LoopModel:
    """The linearised inner loop of one servo setting: s⁺ = A s + B r; outputs C s."""

    a: FloatArray  # (18, 18)
    b: FloatArray  # (18, 3): actuator targets, µm
    c_gauge: FloatArray  # (3, 18): gauge readings, µm
    c_pose: FloatArray  # (3, 18): pose (x µm, y µm, γ µrad)
    jacobian: FloatArray  # eq. 5 as the plant has it (targets = J⁻¹ pose)
    rate_hz: float

    def response(self, f_hz: FloatArray, c: FloatArray) -> FloatArray:
        """C (zI − A)⁻¹ B J⁻¹ at z = exp(jωT): (n_f, 3, 3) complex, pose DOF in → out."""
        z = np.exp(2j * np.pi * np.asarray(f_hz) / self.rate_hz)
        eye = np.eye(self.a.shape[0])
        rhs = self.b @ np.linalg.inv(self.jacobian)
        return np.array([c @ np.linalg.solve(zi * eye - self.a, rhs) for zi in z])

    def radius(self) -> float:
        """Largest |closed-loop pole|: below 1, the loop is stable."""
        return float(np.max(np.abs(np.linalg.eigvals(self.a))))


def loop_builder(params: PlantParams | None = None) -> Callable[[float], LoopModel]:
    """The inner loop of ``params`` (small-signal, see the module docstring) as a function
    of a factor on the volts-to-extension slope (1 = the plant's): one stage built."""
    p = params if params is not None else PlantParams()
    stage = SimulatedStage(replace(p, sensor_noise=(0.0, 0.0, 0.0), strain_noise_um=0.0))
    pars = dict(zip(k.PARS, stage.pars.tolist(), strict=True))
    mech = stage.mechanism
    ad, bd = np.array(mech.ad), np.array(mech.bd)
    ta, tb = pars["tip_from_free"], pars["tip_from_lever"]
    slope = pars["free_um_per_v"] * pars["weight_linear"]
    kp, ki_t = pars["kp_v_per_um"], pars["ki_ts_v_per_um"]
    nb0, nb1, nb2, na1, na2 = p.servo_notch
    c_pose = np.zeros((3, _N_S))
    c_pose[:, :3] = mech.geometry_jacobian @ mech.skew
    jac = np.array(p.jacobian)

    def build(gain: float) -> LoopModel:
        h = gain * slope

        def period(s: FloatArray, r: FloatArray) -> tuple[FloatArray, FloatArray]:
            """One servo period of the linear loop: (next state, gauge read this period)."""
            x, u_prev, integ, z1, z2 = s[:6], s[6:9], s[9:12], s[12:15], s[15:18]
            g = ta * u_prev + tb * x[:3]  # 1. the gauge on the tip, u held since k − 1
            e = r - g
            integ = integ + ki_t * e  # 2. integral (conditional integration never trips)
            pi = integ + kp * e
            v = nb0 * pi + z1  # the notch, direct form II transposed, as the kernel
            z1, z2 = nb1 * pi - na1 * v + z2, nb2 * pi - na2 * v
            u = h * v  # 3.-4. no slew or clip; play operators held
            return np.concatenate([ad @ x + bd @ u, u, integ, z1, z2]), g  # 5. exact ZOH

        zero_s, zero_r = np.zeros(_N_S), np.zeros(3)
        a = np.column_stack([period(col, zero_r)[0] for col in np.eye(_N_S)])
        b = np.column_stack([period(zero_s, col)[0] for col in np.eye(3)])
        c_gauge = np.column_stack([period(col, zero_r)[1] for col in np.eye(_N_S)])
        return LoopModel(a, b, c_gauge, c_pose, jac, p.servo_rate_hz)

    return build


def linearise(params: PlantParams | None = None, gain: float = 1.0) -> LoopModel:
    """The linearised inner loop of ``params`` (loop gain scaled by ``gain``)."""
    return loop_builder(params)(gain)


def gain_margin(params: PlantParams | None = None, upper: float = 64.0) -> float:
    """Factor on the loop gain at which the inner loop turns unstable (bisection to 0.1 %;
    below 1 the loop is unstable as it stands; ``upper`` when still stable there)."""
    build = loop_builder(params)

    def stable(g: float) -> bool:
        return build(g).radius() < 1.0

    if stable(upper):
        return upper
    lo, hi = 0.0, upper
    while hi - lo > 1e-3 * max(lo, 1e-3):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


@dataclass(frozen=True)
class BodeCurve:
    """One servo's closed-loop response per pose DOF (a target step in that DOF, read on
    it): ``pose`` on the true pose, ``gauge`` on J·gauge; magnitude in dB, phase in deg."""

    servo: Servo
    stable: bool
    radius: float  # largest |closed-loop pole|
    gain_margin: float
    pose_db: FloatArray  # (n_f, 3)
    pose_deg: FloatArray
    gauge_db: FloatArray
    gauge_deg: FloatArray

    def peak_db(self, f_hz: FloatArray, band_hz: tuple[float, float]) -> tuple[float, ...]:
        """Largest pose magnitude per DOF over band_hz (dB)."""
        sel = (f_hz >= band_hz[0]) & (f_hz <= band_hz[1])
        return tuple(float(v) for v in self.pose_db[sel].max(axis=0))


def _db_deg(h: FloatArray) -> tuple[FloatArray, FloatArray]:
    diag = np.einsum("fii->fi", h)
    mag = 20.0 * np.log10(np.maximum(np.abs(diag), 1e-300))
    return mag, np.degrees(np.unwrap(np.angle(diag), axis=0))


def bode_curve(servo: Servo, f_hz: FloatArray, base: PlantParams | None = None) -> BodeCurve:
    """The closed-loop response of ``servo`` on the plant ``base`` at f_hz."""
    p = servo.params(base if base is not None else PlantParams())
    m = linearise(p)
    radius = m.radius()
    pose_db, pose_deg = _db_deg(m.response(f_hz, m.c_pose))
    g = m.response(f_hz, m.c_gauge)
    gauge_db, gauge_deg = _db_deg(np.einsum("ij,fjk->fik", m.jacobian, g))
    return BodeCurve(servo, radius < 1.0, radius, gain_margin(p), pose_db, pose_deg,
                     gauge_db, gauge_deg)  # fmt: skip


@dataclass(frozen=True)
class KernelPoint:
    """The simulated stage's response at one frequency against the linearisation's."""

    f_hz: float
    kernel_db: float
    kernel_deg: float
    linear_db: float
    linear_deg: float


def _wrap_deg(deg: float) -> float:
    """An angle in (−180, 180] degrees."""
    return float(180.0 - (180.0 - deg) % 360.0)


def _fit(t_s: FloatArray, y: FloatArray, f_hz: float) -> complex:
    """Complex amplitude of y at f_hz (least squares on offset, cos, sin)."""
    w = 2 * np.pi * f_hz * t_s
    basis = np.column_stack([np.ones_like(t_s), np.cos(w), np.sin(w)])
    coef = np.linalg.lstsq(basis, y, rcond=None)[0]
    return complex(coef[1], -coef[2])  # y ≈ Re(A e^{jωt}) with A = c − j s


def kernel_check(
    f_hz: Sequence[float],
    dof: int = 0,
    amplitude: float = 0.02,
    base: PlantParams | None = None,
    centre_um: float = 5.0,
) -> tuple[KernelPoint, ...]:
    """Drive the compiled plant (noise off) at each frequency with targets
    centre + J⁻¹·(amplitude·(1 − cos ωt) down in pose DOF ``dof``), after settling at the
    centre so the play operators hold; fit the pose's response over whole cycles."""
    p = replace(
        base if base is not None else PlantParams(), sensor_noise=(0.0, 0.0, 0.0),
        strain_noise_um=0.0,
    )  # fmt: skip
    m = linearise(p)
    lin = _db_deg(m.response(np.asarray(f_hz, dtype=float), m.c_pose))
    jinv = np.linalg.inv(np.array(p.jacobian))
    dt = 1.0 / p.servo_rate_hz
    points = []
    for i, f in enumerate(f_hz):
        stage = SimulatedStage(p)
        centre = np.full(3, centre_um)
        stage.advance(centre.tolist(), 0.05)  # settle at the centre
        n_skip = round(0.03 / dt)  # transients of the modes (ζ = 0.02: ~6 ms)
        n_fit = max(round(0.02 / dt), round(8 / f / dt))
        rows = np.empty((n_skip + n_fit, 2))
        for n in range(n_skip + n_fit):
            t = n * dt
            cmd = -amplitude * (1.0 - np.cos(2 * np.pi * f * t))  # down: operators held
            r = stage.advance_vector(centre + jinv[:, dof] * cmd, dt)
            rows[n] = (t, r[k.R_TRUE + dof])
        # The target set at k is applied from k; the pose read after the period is k + 1.
        resp = _fit(rows[n_skip:, 0] + dt, rows[n_skip:, 1], f) / amplitude  # input: A cos ωt
        points.append(KernelPoint(float(f), float(20 * np.log10(abs(resp))),
                                  float(np.degrees(np.angle(resp))),
                                  float(lin[0][i, dof]), _wrap_deg(lin[1][i, dof])))  # fmt: skip
    return tuple(points)


CHECK_HZ = (100.0, 500.0, 1000.0, 1270.0, 1434.0, 2000.0, 2749.0)


@dataclass(frozen=True)
class BodeResult:
    f_hz: FloatArray
    modes_hz: tuple[float, ...]
    curves: tuple[BodeCurve, ...]
    check: tuple[KernelPoint, ...]  # the kernel against the first curve, x

    def to_dict(self) -> dict[str, Any]:
        band = (0.9 * self.modes_hz[0], 1.1 * self.modes_hz[-1])
        return {
            "method": "linearisation of the kernel's servo period (small signal), "
            "z-domain response; check: sinusoidal targets on the compiled plant",
            "f_hz": self.f_hz.tolist(),
            "modes_hz": list(self.modes_hz),
            "curves": [_curve_dict(c, self.f_hz, self.modes_hz, band) for c in self.curves],
            "check": [
                {
                    "f_hz": p.f_hz,
                    "kernel_db": p.kernel_db,
                    "kernel_deg": p.kernel_deg,
                    "linear_db": p.linear_db,
                    "linear_deg": p.linear_deg,
                }
                for p in self.check
            ],
        }


def _per_dof(values: Sequence[float]) -> dict[str, float]:
    return dict(zip(POSE_FIELDS, (float(v) for v in values), strict=True))


def _bandwidth_hz(f_hz: FloatArray, db: FloatArray) -> float | None:
    """First frequency where the magnitude falls 3 dB below its value at the lowest."""
    below = np.nonzero(db < db[0] - 3.0)[0]
    return float(f_hz[below[0]]) if len(below) else None


def _curve_dict(
    c: BodeCurve, f_hz: FloatArray, modes_hz: Sequence[float], band: tuple[float, float]
) -> dict[str, Any]:
    at_modes = [int(np.argmin(np.abs(f_hz - m))) for m in modes_hz]
    return {
        "label": c.servo.label,
        "kp_v_per_um": c.servo.kp_v_per_um,
        "ki_v_per_um_s": c.servo.ki_v_per_um_s,
        "notch_hz": c.servo.notch_hz,
        "stable": c.stable,
        "pole_radius": c.radius,
        "gain_margin": c.gain_margin,
        "bandwidth_hz": {
            f: _bandwidth_hz(f_hz, c.pose_db[:, i]) for i, f in enumerate(POSE_FIELDS)
        },
        "peak_db_over_modes": _per_dof(c.peak_db(f_hz, band)),
        "at_modes_db": [_per_dof(c.pose_db[i]) for i in at_modes],
        "pose_db": {f: c.pose_db[:, i].tolist() for i, f in enumerate(POSE_FIELDS)},
        "pose_deg": {f: c.pose_deg[:, i].tolist() for i, f in enumerate(POSE_FIELDS)},
        "gauge_db": {f: c.gauge_db[:, i].tolist() for i, f in enumerate(POSE_FIELDS)},
        "gauge_deg": {f: c.gauge_deg[:, i].tolist() for i, f in enumerate(POSE_FIELDS)},
    }


def frequency_grid(
    f_min_hz: float, f_max_hz: float, n: int, modes_hz: Sequence[float]
) -> FloatArray:
    """Log-spaced frequencies with the modal frequencies in, so their peaks are sampled."""
    if not 0 < f_min_hz < f_max_hz:
        raise ValueError("require 0 < f_min_hz < f_max_hz")
    if n < 2:
        raise ValueError("require n >= 2")
    grid = np.geomspace(f_min_hz, f_max_hz, n)
    inside = [m for m in modes_hz if f_min_hz < m < f_max_hz]
    return np.unique(np.concatenate([grid, np.array(inside, dtype=np.float64)]))


def bode(
    f_min_hz: float = 10.0,
    f_max_hz: float = 4990.0,
    n: int = 600,
    servos: Sequence[Servo] | None = None,
    check: bool = True,
    params: PlantParams | None = None,
) -> BodeResult:
    """The inner loop's response for each servo (default: now, without the notch, before)
    on the plant ``params``, and (``check``) the kernel's response at ``CHECK_HZ``."""
    p = params if params is not None else PlantParams()
    nyquist = p.servo_rate_hz / 2.0
    if not f_max_hz < nyquist:
        raise ValueError(f"f_max_hz must be below the servo's Nyquist frequency, {nyquist:g} Hz")
    chosen = tuple(servos) if servos is not None else default_servos(p)
    if not chosen:
        raise ValueError("no servo to analyse")
    modes = tuple(float(v) for v in modal_frequencies_hz(build_mechanism(p)))
    f_hz = frequency_grid(f_min_hz, f_max_hz, n, modes)
    curves = tuple(bode_curve(s, f_hz, p) for s in chosen)
    points = kernel_check(CHECK_HZ, 0, base=chosen[0].params(p)) if check else ()
    return BodeResult(f_hz, modes, curves, points)
