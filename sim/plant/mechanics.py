"""The mechanism: lever dynamics from eq. 4, its exact discretisation, and its output map.

Coordinates are the lever inputs q (µm, one per limb): the displacement each PZT imposes
on its lever through the base compliance. The stack is a spring k_p with free extension u;
its tip (massless, where the strain gauge sits) reaches l = (k_p u + k_b q) / (k_p + k_b),
so the lever sees the series spring k_s = k_p k_b / (k_p + k_b) and

    M q̈ + C q̇ + (K + k_s I) q = k_s u            (K: eq. 4, N/m)

with M the platform's mass and inertia reflected through the kinematics. At rest
q = k_b (K + k_b I)⁻¹ l, and the pose is the exact 3RRR geometry (sim.geometry) of the
skewed lever input S q, with S chosen so that the linearised map from l is eq. 5.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim import geometry
from sim.plant.params import PlantParams
from sim.types import FloatArray

_N_PER_UM = 1e6  # N/µm in N/m


def _frozen(a: NDArray[np.floating[Any]]) -> FloatArray:
    b = np.array(a, dtype=np.float64)
    b.setflags(write=False)
    return b


def geometry_hessian(h_um: float = 1.0) -> FloatArray:
    """Second derivatives of the exact forward kinematics at rest, (3, 3, 3).

    ``H[k, i, j]`` = ∂²pose_k/∂Δl_i∂Δl_j in µm/µm² (γ: µrad/µm²), by central differences
    of ``sim.geometry.forward``; the quadratic term is all of its non-linearity that
    matters over ±10 µm (the cubic term is below 0.1 nm there).
    """

    def f(v: FloatArray) -> FloatArray:
        return np.array(geometry.forward(v), dtype=np.float64)

    hess = np.zeros((3, 3, 3))
    eye = np.eye(3) * h_um
    for i, j in itertools.product(range(3), repeat=2):
        if j < i:
            continue
        ei, ej = eye[i], eye[j]
        d = f(ei + ej) - f(ei - ej) - f(ej - ei) + f(-ei - ej)
        hess[:, i, j] = hess[:, j, i] = d / (4.0 * h_um * h_um)
    return hess


@dataclass(frozen=True)
class Mechanism:
    """Matrices of the lever dynamics and of the maps to the gauge and the pose."""

    mass_kg: FloatArray  # M, reflected to the lever inputs
    stiffness_n_per_m: FloatArray  # K + k_s I
    damping_n_s_per_m: FloatArray  # C, modal damping ratio ζ on every mode
    force_gain_n_per_m: float  # k_s: force per µm of (u − q), in N/m
    transmission: FloatArray  # T_dc: q = T_dc l at rest
    skew: FloatArray  # S: lever input seen by the geometry
    geometry_jacobian: FloatArray  # eq. 3 from the exact geometry
    geometry_hessian: FloatArray  # (3, 3, 3), see geometry_hessian()
    tip_from_free: float  # ∂l/∂u
    tip_from_lever: float  # ∂l/∂q
    ad: FloatArray  # exact ZOH over one servo period: x⁺ = ad x + bd u, x = (q, q̇)
    bd: FloatArray


def _mass_matrix(p: PlantParams, pose_per_lever: FloatArray) -> FloatArray:
    """Kinetic energy ½ q̇ᵀ M q̇ of the platform moving as pose = J_p q̇ (J_p in m/m, rad/m)."""
    inertia = np.diag([p.platform_mass_kg, p.platform_mass_kg, p.platform_inertia_kg_m2])
    m = pose_per_lever.T @ inertia @ pose_per_lever + p.lever_mass_kg * np.eye(3)
    return np.asarray(0.5 * (m + m.T), dtype=np.float64)


def _modes(k: FloatArray, m: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Generalised eigenproblem K φ = ω² M φ (symmetric, M > 0): ω² ascending and the
    mass-normalised modes Φ (Φᵀ M Φ = I), through M = L Lᵀ and the symmetric L⁻¹ K L⁻ᵀ.

    numpy, not scipy: importing scipy.linalg costs a CLI run ~0.2 s, the stage needs
    nothing else from it."""
    chol = np.linalg.cholesky(m)
    inv = np.linalg.inv(chol)
    a = inv @ k @ inv.T
    w2, y = np.linalg.eigh(0.5 * (a + a.T))
    return np.asarray(w2, dtype=np.float64), np.asarray(inv.T @ y, dtype=np.float64)


def _expm(a: FloatArray) -> FloatArray:
    """Matrix exponential by scaling and squaring: Taylor to degree 18 of a/2^s with
    ‖a/2^s‖₁ ≤ ½ (truncation below 1e-22), then squared s times. The caller scales the
    state so that the entries weigh alike (``_zoh``)."""
    norm = float(np.max(np.sum(np.abs(a), axis=0)))
    s = max(0, int(np.ceil(np.log2(norm / 0.5)))) if norm > 0 else 0
    b = a / 2.0**s
    term = np.eye(a.shape[0])
    e = term.copy()
    for k in range(1, 19):
        term = term @ b / k
        e = e + term
    for _ in range(s):
        e = e @ e
    return np.asarray(e, dtype=np.float64)


def _modal_damping(m: FloatArray, k: FloatArray, zeta: float) -> FloatArray:
    """C = M Φ diag(2ζω) Φᵀ M with mass-normalised modes Φ: every mode damped by ζ."""
    w2, phi = _modes(k, m)
    mphi = m @ phi
    return np.asarray(mphi @ np.diag(2.0 * zeta * np.sqrt(w2)) @ mphi.T, dtype=np.float64)


def _zoh(a: FloatArray, b: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """Exact discretisation with the input held over dt_s: exp of the augmented matrix.

    The state (q, q̇) is scaled to (q, q̇/ω) with ω the fastest mode, so that the matrix
    is balanced and the exponential accurate to rounding in every entry."""
    n, m = b.shape
    half = n // 2
    omega = float(np.sqrt(np.max(np.abs(np.linalg.eigvals(a[half:, :half])))))
    d = np.concatenate([np.ones(half), np.full(n - half, max(omega, 1.0)), np.ones(m)])
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = a, b
    e = _expm(aug * dt_s / d[:, None] * d[None, :]) * d[:, None] / d[None, :]
    return e[:n, :n], e[:n, n:]


def build_mechanism(p: PlantParams) -> Mechanism:
    """Assemble and discretise the mechanism of ``p`` (done once, at stage construction)."""
    kp, kb = p.stack_stiffness_n_per_um, p.base_stiffness_n_per_um
    k_s = kp * kb / (kp + kb) * _N_PER_UM
    k4 = p.stiffness_n_per_m
    transmission = np.linalg.solve(k4 / _N_PER_UM + kb * np.eye(3), kb * np.eye(3))
    j_geo = geometry.linearise()[0]
    skew = np.linalg.solve(j_geo, p.jacobian) @ np.linalg.inv(transmission)
    mass = _mass_matrix(p, j_geo @ skew)
    k_tot = k4 + k_s * np.eye(3)
    damping = _modal_damping(mass, k_tot, p.damping_ratio)
    minv = np.linalg.inv(mass)
    a = np.block([[np.zeros((3, 3)), np.eye(3)], [-minv @ k_tot, -minv @ damping]])
    b = np.vstack([np.zeros((3, 3)), minv * k_s])
    ad, bd = _zoh(a, b, p.servo_period_s)
    return Mechanism(
        mass_kg=_frozen(mass),
        stiffness_n_per_m=_frozen(k_tot),
        damping_n_s_per_m=_frozen(damping),
        force_gain_n_per_m=k_s,
        transmission=_frozen(transmission),
        skew=_frozen(skew),
        geometry_jacobian=_frozen(j_geo),
        geometry_hessian=_frozen(geometry_hessian()),
        tip_from_free=kp / (kp + kb),
        tip_from_lever=kb / (kp + kb),
        ad=_frozen(ad),
        bd=_frozen(bd),
    )


def modal_frequencies_hz(mech: Mechanism) -> FloatArray:
    """Undamped natural frequencies (Hz), ascending: √eig(M⁻¹(K + k_s I)) / 2π."""
    w2 = _modes(mech.stiffness_n_per_m, mech.mass_kg)[0]
    return np.asarray(np.sqrt(w2) / (2.0 * np.pi), dtype=np.float64)


def dc_tip_per_free(mech: Mechanism) -> FloatArray:
    """Static tip extension per free extension, l = G u (3x3): the loaded-stroke ratio."""
    q_per_u = np.linalg.solve(mech.stiffness_n_per_m, mech.force_gain_n_per_m * np.eye(3))
    return np.asarray(mech.tip_from_free * np.eye(3) + mech.tip_from_lever * q_per_u)


def pose_from_lever(
    mech: Mechanism, q_um: FloatArray, rotation_coupling: float, stroke_span_um: float
) -> FloatArray:
    """Pose (x µm, y µm, γ µrad) of lever inputs q (µm): exact geometry to second order.

    The geometry sees the skewed input v = S q; the rotation then loses the fraction
    κ (l₁l₂ + l₂l₃ + l₃l₁)/S² with l = T_dc⁻¹ q the equivalent tip extensions.
    """
    v = mech.skew @ q_um
    pose = mech.geometry_jacobian @ v + 0.5 * np.einsum("kij,i,j->k", mech.geometry_hessian, v, v)
    l_eq = np.linalg.solve(mech.transmission, q_um)
    cross = l_eq[0] * l_eq[1] + l_eq[1] * l_eq[2] + l_eq[2] * l_eq[0]
    pose[2] *= 1.0 - rotation_coupling * cross / (stroke_span_um * stroke_span_um)
    return np.asarray(pose, dtype=np.float64)
