"""Exact 3RRR pseudo-rigid-body geometry and its non-linear kinematics.

The PRBM (Howell 2001; paper section 3) treats hinges A, B, C of every limb as revolute
joints. Limb i is limb 1 rotated by −120°(i−1) about the platform centre (clockwise
numbering). The lever rotates by ΔθA = −Δl/d; link A→B (L1) turns with it, link B→C
(L2) turns by ΔθA + ΔθB, and the platform by Δγ = ΔθA + ΔθB + ΔθC.

Loop closure of limb i (the paper's complex-number method, eliminated for θB):
    |p + R(γ) c_i − B_i(θA_i)| = L2,   B_i = A_i + L1·e^{j(α1_i + θA_i)}
Forward kinematics solves these three equations for (x, y, γ) by Newton's method;
inverse kinematics is a closed-form circle–circle intersection per limb.
Internal units are mm and rad; the public functions take µm and µrad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from sim.types import Actuators, FloatArray, Pose

_UM_PER_MM = 1e3
_URAD_PER_RAD = 1e6
_LIMB_ROTATIONS_DEG = (0.0, -120.0, -240.0)


@dataclass(frozen=True)
class LimbRest:
    """Rest positions (mm) and link directions (rad) of one limb in the stage frame."""

    a_mm: tuple[float, float]  # hinge A: the lever pivot on the base
    b_mm: tuple[float, float]  # hinge B
    c_mm: tuple[float, float]  # hinge C: joint to the platform
    ab_angle_rad: float  # direction α1 of link A→B
    bc_angle_rad: float  # direction α2 of link B→C


@dataclass(frozen=True)
class Geometry:
    """Limb 1 of the 3RRR stage (DESIGN.md), mm and degrees; the others follow by symmetry."""

    c_radius_mm: float = 29.52
    c_angle_deg: float = 12.22
    bc_length_mm: float = 10.998  # L2
    bc_angle_deg: float = 126.044
    ab_length_mm: float = 17.707  # L1
    ab_angle_deg: float = 52.448
    lever_arm_mm: float = 3.497  # d: ΔθA = −Δl/d
    limbs: tuple[LimbRest, LimbRest, LimbRest] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("c_radius_mm", "bc_length_mm", "ab_length_mm", "lever_arm_mm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"require {name} > 0")
        limbs = []
        for rot_deg in _LIMB_ROTATIONS_DEG:
            c_ang = math.radians(self.c_angle_deg + rot_deg)
            a2 = math.radians(self.bc_angle_deg + rot_deg)
            a1 = math.radians(self.ab_angle_deg + rot_deg)
            c = (self.c_radius_mm * math.cos(c_ang), self.c_radius_mm * math.sin(c_ang))
            b = (c[0] - self.bc_length_mm * math.cos(a2), c[1] - self.bc_length_mm * math.sin(a2))
            a = (b[0] - self.ab_length_mm * math.cos(a1), b[1] - self.ab_length_mm * math.sin(a1))
            limbs.append(LimbRest(a, b, c, a1, a2))
        object.__setattr__(self, "limbs", tuple(limbs))


DEFAULT_GEOMETRY = Geometry()


@dataclass(frozen=True)
class HingeAngles:
    """Exact hinge rotations from rest, µrad, one value per limb."""

    theta_a_urad: tuple[float, float, float]
    theta_b_urad: tuple[float, float, float]
    theta_c_urad: tuple[float, float, float]


def _residuals_and_jacobian(
    g: Geometry, thetas_a: tuple[float, float, float], q: tuple[float, float, float]
) -> tuple[list[float], list[list[float]]]:
    """Loop-closure residuals f_i = |C_i − B_i|² − L2² (mm²) and ∂f/∂(x, y, γ)."""
    x, y, gam = q
    cg, sg = math.cos(gam), math.sin(gam)
    res: list[float] = []
    jac: list[list[float]] = []
    for limb, th in zip(g.limbs, thetas_a, strict=True):
        ux = limb.c_mm[0] * cg - limb.c_mm[1] * sg
        uy = limb.c_mm[0] * sg + limb.c_mm[1] * cg
        ang = limb.ab_angle_rad + th
        rx = x + ux - limb.a_mm[0] - g.ab_length_mm * math.cos(ang)
        ry = y + uy - limb.a_mm[1] - g.ab_length_mm * math.sin(ang)
        res.append(rx * rx + ry * ry - g.bc_length_mm * g.bc_length_mm)
        jac.append([2.0 * rx, 2.0 * ry, 2.0 * (ry * ux - rx * uy)])
    return res, jac


def _solve3(m: list[list[float]], b: list[float]) -> tuple[float, float, float]:
    """Cramer's rule for a 3x3 system: cheaper than numpy at this size in pure Python."""
    (a, bb, c), (d, e, f), (gg, h, i) = m
    co0, co1, co2 = e * i - f * h, f * gg - d * i, d * h - e * gg
    det = a * co0 + bb * co1 + c * co2
    if det == 0.0:
        raise ArithmeticError("singular loop-closure Jacobian")
    x0 = (b[0] * co0 + bb * (f * b[2] - b[1] * i) + c * (b[1] * h - e * b[2])) / det
    x1 = (a * (b[1] * i - f * b[2]) + b[0] * co1 + c * (d * b[2] - b[1] * gg)) / det
    x2 = (a * (e * b[2] - b[1] * h) + bb * (b[1] * gg - d * b[2]) + b[0] * co2) / det
    return x0, x1, x2


def _linear_start(g: Geometry) -> list[list[float]]:
    """Newton start: the exact linearisation at rest, pose (mm, rad) per Δl (mm).

    Held as Python floats: numpy scalars would make the scalar solve several times slower.
    """
    start = _LINEARISATION_CACHE.get(g)
    if start is None:
        start = (linearise(g)[0] / np.array([[1.0], [1.0], [1e3]])).tolist()
        _LINEARISATION_CACHE[g] = start
    return start


_LINEARISATION_CACHE: dict[Geometry, list[list[float]]] = {}


def _three_floats(values: ArrayLike) -> tuple[float, float, float]:
    if isinstance(values, tuple) and len(values) == 3:
        return float(values[0]), float(values[1]), float(values[2])
    a = np.asarray(values, dtype=np.float64).reshape(3)
    return float(a[0]), float(a[1]), float(a[2])


def forward(
    l_um: Actuators | tuple[float, float, float] | ArrayLike,
    geometry: Geometry = DEFAULT_GEOMETRY,
    tol_mm: float = 1e-13,
    max_iter: int = 8,
) -> Pose:
    """Exact forward kinematics: Newton on the loop closure from the linear start.

    Converges quadratically: from the linear start (nm away) the second or third step is
    below tol_mm (1e-13 mm = 1e-7 nm; γ likewise in rad), the float floor of |f| ~ 1e-14 mm².
    """
    g = geometry
    l1, l2, l3 = _three_floats(l_um)
    if not (math.isfinite(l1) and math.isfinite(l2) and math.isfinite(l3)):
        raise ValueError("l_um must be finite")
    d_mm = g.lever_arm_mm * _UM_PER_MM
    thetas = (-l1 / d_mm, -l2 / d_mm, -l3 / d_mm)
    j0 = _linear_start(g)
    lm = (l1 / _UM_PER_MM, l2 / _UM_PER_MM, l3 / _UM_PER_MM)
    q = (
        j0[0][0] * lm[0] + j0[0][1] * lm[1] + j0[0][2] * lm[2],
        j0[1][0] * lm[0] + j0[1][1] * lm[1] + j0[1][2] * lm[2],
        j0[2][0] * lm[0] + j0[2][1] * lm[1] + j0[2][2] * lm[2],
    )
    for _ in range(max_iter):
        res, jac = _residuals_and_jacobian(g, thetas, q)
        dx, dy, dg = _solve3(jac, res)
        q = (q[0] - dx, q[1] - dy, q[2] - dg)
        if max(abs(dx), abs(dy), abs(dg)) < tol_mm:
            return Pose(q[0] * _UM_PER_MM, q[1] * _UM_PER_MM, q[2] * _URAD_PER_RAD)
    raise ArithmeticError(f"loop closure did not converge for l_um={(l1, l2, l3)}")


def residuals_mm2(l_um: ArrayLike, pose: Pose, geometry: Geometry = DEFAULT_GEOMETRY) -> FloatArray:
    """Loop-closure residuals |C_i − B_i|² − L2² (mm²) of a pose for given extensions."""
    l_vec = np.asarray(l_um, dtype=np.float64).reshape(3)
    d_mm = geometry.lever_arm_mm * _UM_PER_MM
    thetas = (-l_vec[0] / d_mm, -l_vec[1] / d_mm, -l_vec[2] / d_mm)
    q = (pose.x_um / _UM_PER_MM, pose.y_um / _UM_PER_MM, pose.gamma_urad / _URAD_PER_RAD)
    res, _ = _residuals_and_jacobian(
        geometry, (float(thetas[0]), float(thetas[1]), float(thetas[2])), q
    )
    return np.array(res)


def _platform_joints_mm(g: Geometry, pose: Pose) -> list[tuple[float, float]]:
    x, y = pose.x_um / _UM_PER_MM, pose.y_um / _UM_PER_MM
    gam = pose.gamma_urad / _URAD_PER_RAD
    cg, sg = math.cos(gam), math.sin(gam)
    return [
        (x + lb.c_mm[0] * cg - lb.c_mm[1] * sg, y + lb.c_mm[0] * sg + lb.c_mm[1] * cg)
        for lb in g.limbs
    ]


def _hinge_b_mm(g: Geometry, limb: LimbRest, c: tuple[float, float]) -> tuple[float, float]:
    """Circle–circle intersection: B is L1 from A and L2 from C, on the rest branch."""
    dx, dy = c[0] - limb.a_mm[0], c[1] - limb.a_mm[1]
    dist = math.hypot(dx, dy)
    l1, l2 = g.ab_length_mm, g.bc_length_mm
    if not abs(l1 - l2) < dist < l1 + l2:
        raise ValueError("pose outside the linkage's reach")
    along = (l1 * l1 - l2 * l2 + dist * dist) / (2.0 * dist)
    h = math.sqrt(max(l1 * l1 - along * along, 0.0))
    # The rest branch: the side of A→C on which B lies at rest.
    rbx, rby = limb.b_mm[0] - limb.a_mm[0], limb.b_mm[1] - limb.a_mm[1]
    rcx, rcy = limb.c_mm[0] - limb.a_mm[0], limb.c_mm[1] - limb.a_mm[1]
    side = 1.0 if rcx * rby - rcy * rbx > 0 else -1.0
    ex, ey = dx / dist, dy / dist
    return (
        limb.a_mm[0] + along * ex - side * h * ey,
        limb.a_mm[1] + along * ey + side * h * ex,
    )


def _wrap(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def inverse(pose: Pose, geometry: Geometry = DEFAULT_GEOMETRY) -> Actuators:
    """Exact inverse kinematics: Δl_i = −d·θA_i with B_i from a circle intersection."""
    if not all(math.isfinite(v) for v in pose):
        raise ValueError("pose must be finite")
    g = geometry
    out = []
    for limb, c in zip(g.limbs, _platform_joints_mm(g, pose), strict=True):
        b = _hinge_b_mm(g, limb, c)
        theta_a = _wrap(math.atan2(b[1] - limb.a_mm[1], b[0] - limb.a_mm[0]) - limb.ab_angle_rad)
        out.append(-theta_a * g.lever_arm_mm * _UM_PER_MM)
    return Actuators(out[0], out[1], out[2])


def hinge_angles(
    l_um: ArrayLike, pose: Pose | None = None, geometry: Geometry = DEFAULT_GEOMETRY
) -> HingeAngles:
    """Exact hinge rotations for extensions l_um (pose solved when not given)."""
    g = geometry
    l_vec = _three_floats(l_um)
    p = forward(l_vec, g) if pose is None else pose
    gam = p.gamma_urad / _URAD_PER_RAD
    ta, tb, tc = [], [], []
    for limb, li, c in zip(g.limbs, l_vec, _platform_joints_mm(g, p), strict=True):
        theta_a = -li / (g.lever_arm_mm * _UM_PER_MM)
        ang = limb.ab_angle_rad + theta_a
        bx = limb.a_mm[0] + g.ab_length_mm * math.cos(ang)
        by = limb.a_mm[1] + g.ab_length_mm * math.sin(ang)
        link_bc = _wrap(math.atan2(c[1] - by, c[0] - bx) - limb.bc_angle_rad)
        theta_b = link_bc - theta_a
        ta.append(theta_a * _URAD_PER_RAD)
        tb.append(theta_b * _URAD_PER_RAD)
        tc.append(float(gam - theta_a - theta_b) * _URAD_PER_RAD)
    return HingeAngles((ta[0], ta[1], ta[2]), (tb[0], tb[1], tb[2]), (tc[0], tc[1], tc[2]))


def linearise(geometry: Geometry = DEFAULT_GEOMETRY) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Linearised loop closure at rest (implicit-function theorem on f_i(q, θA) = 0).

    Returns (J, dθB/dΔl, dθC/dΔl): J rows x, y in µm/µm and γ in µrad/µm (eq. 3's
    units), hinge matrices in µrad/µm (eq. 1–2's units).
    """
    g = geometry
    zero = (0.0, 0.0, 0.0)
    _, jq = _residuals_and_jacobian(g, zero, zero)
    df_dq = np.array(jq)
    # ∂f_i/∂θA_i = −2 r_i · ∂B_i/∂θA_i with r_i = C_i − B_i at rest.
    df_dth = np.zeros((3, 3))
    for i, lb in enumerate(g.limbs):
        rx, ry = lb.c_mm[0] - lb.b_mm[0], lb.c_mm[1] - lb.b_mm[1]
        dbx = -g.ab_length_mm * math.sin(lb.ab_angle_rad)
        dby = g.ab_length_mm * math.cos(lb.ab_angle_rad)
        df_dth[i, i] = -2.0 * (rx * dbx + ry * dby)
    dth_dl = -np.eye(3) / g.lever_arm_mm  # rad per mm of Δl
    dq_dl = -np.linalg.solve(df_dq, df_dth @ dth_dl)  # (mm, mm, rad) per mm
    # Direction of link B→C: α2 + θA + θB; its rate is Im(dr/r) with r = C − B.
    dtb = np.zeros((3, 3))
    for i, lb in enumerate(g.limbs):
        rx, ry = lb.c_mm[0] - lb.b_mm[0], lb.c_mm[1] - lb.b_mm[1]
        ux, uy = lb.c_mm
        dcx = dq_dl[0] - uy * dq_dl[2]
        dcy = dq_dl[1] + ux * dq_dl[2]
        dbx = -g.ab_length_mm * math.sin(lb.ab_angle_rad) * dth_dl[i]
        dby = g.ab_length_mm * math.cos(lb.ab_angle_rad) * dth_dl[i]
        drx, dry = dcx - dbx, dcy - dby
        dtb[i] = (rx * dry - ry * drx) / (rx * rx + ry * ry) - dth_dl[i]
    dtc = dq_dl[2][None, :] - dth_dl - dtb
    # mm/mm is µm/µm; rad/mm is 1e3 µrad/µm.
    jac = dq_dl * np.array([[1.0], [1.0], [1e3]])
    return jac, dtb * 1e3, dtc * 1e3
