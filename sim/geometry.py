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
    # Flat float tuples for the Newton solve, built on first use (see _solver_constants).
    _solver: tuple[float, ...] | None = field(init=False, repr=False, compare=False, default=None)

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


# Newton's error obeys e_{k+1} ≈ M·e_k² with M ≈ 0.08 /mm for this linkage (measured over
# Δl in −5…20 µm: 470 nm → 0.018 nm → float floor). Stopping once M_BOUND·step² < tol, with
# M_BOUND ten times the measured M, skips the purely confirming third iteration.
_NEWTON_M_BOUND_PER_MM = 1.0


_QUAD_STEP_UM = 1.0  # finite-difference step for the second-order start


def _solver_constants(g: Geometry) -> tuple[float, ...]:
    """Flat constants of the Newton solve, as plain Python floats.

    Layout: per limb (A_x, A_y, c_x, c_y, α1) [0:15]; L1, L2², d in µm [15:18]; the
    linear start [18:27] as (mm, mm, rad) per µm; the platform joint radius (mm) [27]; the
    second-order start [28:46] as (mm, mm, rad) per µm² of (l1², l2², l3², l1l2, l1l3, l2l3).
    Attribute access and numpy scalars would make the scalar solve several times slower.
    """
    if g._solver is not None:
        return g._solver
    values: list[float] = []
    for lb in g.limbs:
        values += [lb.a_mm[0], lb.a_mm[1], lb.c_mm[0], lb.c_mm[1], lb.ab_angle_rad]
    values += [g.ab_length_mm, g.bc_length_mm**2, g.lever_arm_mm * _UM_PER_MM]
    start = linearise(g)[0] / np.array([[_UM_PER_MM], [_UM_PER_MM], [_URAD_PER_RAD]])
    values += [float(v) for v in start.ravel()]
    values.append(g.c_radius_mm)
    linear_only = np.array([*values, *([0.0] * 18)])
    values += _second_order_start(linear_only)
    constants = tuple(values)
    object.__setattr__(g, "_solver", constants)
    return constants


def _second_order_start(k: FloatArray) -> list[float]:
    """Taylor terms ½·∂²q/∂l_i∂l_j at rest, by central differences of the exact solve.

    With h = 1 µm the quotient's rounding (~1e-13 mm / h²) and truncation (h² times the
    fourth derivative / 12) are orders below the terms (~1e-7 mm/µm²). The start then misses
    the solution by third-order terms only (≤ 0.25 nm over 0…10 µm, 2 nm over −5…20 µm,
    against 450 nm for the linear start), so one Newton step is enough over the stroke.
    """
    h = _QUAD_STEP_UM
    eye = np.eye(3) * h
    pairs = [(0, 1), (0, 2), (1, 2)]
    points = [np.zeros(3), *eye, *(-eye)]
    points += [eye[i] + sj * eye[j] for i, j in pairs for sj in (1.0, -1.0)]
    points += [-eye[i] + sj * eye[j] for i, j in pairs for sj in (1.0, -1.0)]
    q = _solve_many(k, np.array(points), 1e-15, 8)
    q0, plus, minus = q[0], q[1:4], q[4:7]
    up, down = q[7:13].reshape(3, 2, 3), q[13:19].reshape(3, 2, 3)  # [pair, sign of j, dof]
    diag = (plus + minus - 2.0 * q0) / (2.0 * h * h)  # rows: monomials l_i², columns: dof
    cross = (up[:, 0] - up[:, 1] - down[:, 0] + down[:, 1]) / (4.0 * h * h)
    return [float(v) for v in np.vstack([diag, cross]).T.ravel()]


def _start(k: tuple[float, ...], l1: float, l2: float, l3: float) -> tuple[float, float, float]:
    """Newton start (mm, mm, rad): second-order Taylor expansion of the solution at rest."""
    m0, m1, m2, m3, m4, m5 = l1 * l1, l2 * l2, l3 * l3, l1 * l2, l1 * l3, l2 * l3
    x = k[18] * l1 + k[19] * l2 + k[20] * l3
    x += k[28] * m0 + k[29] * m1 + k[30] * m2 + k[31] * m3 + k[32] * m4 + k[33] * m5
    y = k[21] * l1 + k[22] * l2 + k[23] * l3
    y += k[34] * m0 + k[35] * m1 + k[36] * m2 + k[37] * m3 + k[38] * m4 + k[39] * m5
    g = k[24] * l1 + k[25] * l2 + k[26] * l3
    g += k[40] * m0 + k[41] * m1 + k[42] * m2 + k[43] * m3 + k[44] * m4 + k[45] * m5
    return x, y, g


def _three_floats(values: ArrayLike) -> tuple[float, float, float]:
    if isinstance(values, tuple) and len(values) == 3:
        return float(values[0]), float(values[1]), float(values[2])
    a = np.asarray(values, dtype=np.float64).reshape(3)
    return float(a[0]), float(a[1]), float(a[2])


def _newton_step(
    k: tuple[float, ...], b: tuple[float, ...], x: float, y: float, gam: float
) -> tuple[float, float, float]:
    """One Newton step (mm, mm, rad) on f_i = |p + R(γ)c_i − B_i|² − L2², Cramer's rule.

    Rows are ∂f_i/∂(x, y, γ) / 2 against f_i / 2; B_i is fixed since θA_i is given.
    """
    cg, sg = math.cos(gam), math.sin(gam)
    rows = []
    for ci, bi in ((2, 0), (7, 2), (12, 4)):
        ux = k[ci] * cg - k[ci + 1] * sg
        uy = k[ci] * sg + k[ci + 1] * cg
        rx = x + ux - b[bi]
        ry = y + uy - b[bi + 1]
        rows.append((rx, ry, ry * ux - rx * uy, 0.5 * (rx * rx + ry * ry - k[16])))
    (a0, a1, a2, f0), (b0, b1, b2, f1), (c0, c1, c2, f2) = rows
    m0, m1, m2 = b1 * c2 - b2 * c1, b2 * c0 - b0 * c2, b0 * c1 - b1 * c0
    det = a0 * m0 + a1 * m1 + a2 * m2
    if det == 0.0:
        raise ArithmeticError("singular loop-closure Jacobian")
    dx = (f0 * m0 + a1 * (b2 * f2 - f1 * c2) + a2 * (f1 * c1 - b1 * f2)) / det
    dy = (a0 * (f1 * c2 - b2 * f2) + f0 * m1 + a2 * (b0 * f2 - f1 * c0)) / det
    dg = (a0 * (b1 * f2 - f1 * c1) + a1 * (f1 * c0 - b0 * f2) + f0 * m2) / det
    return dx, dy, dg


def forward(
    l_um: Actuators | tuple[float, float, float] | ArrayLike,
    geometry: Geometry = DEFAULT_GEOMETRY,
    tol_mm: float = 1e-13,
    max_iter: int = 8,
) -> Pose:
    """Exact forward kinematics: Newton on the loop closure from a second-order start.

    Converges quadratically: from the start (≤ 0.25 nm off over a 0…10 µm stroke) one step
    reaches the float floor (|f| ~ 1e-14 mm²), two or three from further out; tol_mm bounds
    the error left after the last step (γ counts as arc length at the platform joints).
    """
    k = _solver_constants(geometry)
    l1, l2, l3 = _three_floats(l_um)
    if not (math.isfinite(l1) and math.isfinite(l2) and math.isfinite(l3)):
        raise ValueError("l_um must be finite")
    l1_d, l2_d, l3_d, l1_len = l1 / k[17], l2 / k[17], l3 / k[17], k[15]
    # Hinges B_i only depend on the lever angle θA_i = −Δl_i/d: computed once per solve.
    b = (
        k[0] + l1_len * math.cos(k[4] - l1_d),
        k[1] + l1_len * math.sin(k[4] - l1_d),
        k[5] + l1_len * math.cos(k[9] - l2_d),
        k[6] + l1_len * math.sin(k[9] - l2_d),
        k[10] + l1_len * math.cos(k[14] - l3_d),
        k[11] + l1_len * math.sin(k[14] - l3_d),
    )
    x, y, gam = _start(k, l1, l2, l3)
    stop_step_mm = math.sqrt(tol_mm / _NEWTON_M_BOUND_PER_MM)
    radius_mm = k[27]
    for _ in range(max_iter):
        dx, dy, dg = _newton_step(k, b, x, y, gam)
        x, y, gam = x - dx, y - dy, gam - dg
        if max(abs(dx), abs(dy), abs(dg) * radius_mm) < stop_step_mm:
            return Pose(x * _UM_PER_MM, y * _UM_PER_MM, gam * _URAD_PER_RAD)
    raise ArithmeticError(f"loop closure did not converge for l_um={(l1, l2, l3)}")


def forward_many(
    l_um: ArrayLike,
    geometry: Geometry = DEFAULT_GEOMETRY,
    tol_mm: float = 1e-13,
    max_iter: int = 8,
) -> FloatArray:
    """Exact forward kinematics for many actuator vectors: batched Newton in numpy.

    Parameters
    ----------
    l_um : array_like, shape (N, 3)
        Extensions (Δl1, Δl2, Δl3) in µm.

    Returns
    -------
    ndarray, shape (N, 3)
        Poses (x µm, y µm, γ µrad) solving the loop closure, as ``forward`` row by row.
    """
    ext = np.asarray(l_um, dtype=np.float64)
    if ext.ndim != 2 or ext.shape[1] != 3:
        raise ValueError(f"l_um must have shape (N, 3), got {ext.shape}")
    if not np.all(np.isfinite(ext)):
        raise ValueError("l_um must be finite")
    k = np.array(_solver_constants(geometry))
    q = _solve_many(k, ext, tol_mm, max_iter)
    return np.asarray(q * np.array([_UM_PER_MM, _UM_PER_MM, _URAD_PER_RAD]), dtype=np.float64)


def _solve_many(k: FloatArray, ext: FloatArray, tol_mm: float, max_iter: int) -> FloatArray:
    """Batched Newton from the second-order start: (x mm, y mm, γ rad) per row of ext (µm)."""
    limbs = k[:15].reshape(3, 5)  # rows (A_x, A_y, c_x, c_y, α1)
    ang = limbs[:, 4] - ext / k[17]  # (N, 3): α1_i + θA_i
    bx = limbs[:, 0] + k[15] * np.cos(ang)
    by = limbs[:, 1] + k[15] * np.sin(ang)
    l1, l2, l3 = ext[:, 0], ext[:, 1], ext[:, 2]
    mono = np.column_stack([l1 * l1, l2 * l2, l3 * l3, l1 * l2, l1 * l3, l2 * l3])
    q = ext @ k[18:27].reshape(3, 3).T + mono @ k[28:46].reshape(3, 6).T
    scale = np.array([1.0, 1.0, k[27]])
    stop_step_mm = math.sqrt(tol_mm / _NEWTON_M_BOUND_PER_MM)
    for _ in range(max_iter):
        step = _newton_steps(limbs, k[16], bx, by, q)
        q = q - step
        if len(q) == 0 or np.max(np.abs(step) * scale) < stop_step_mm:
            return np.asarray(q, dtype=np.float64)
    raise ArithmeticError("loop closure did not converge for some rows of l_um")


def _newton_steps(
    limbs: FloatArray, l2_sq: float, bx: FloatArray, by: FloatArray, q: FloatArray
) -> FloatArray:
    """Batched Newton steps (N, 3) for the loop closure; see ``_newton_step``."""
    cg, sg = np.cos(q[:, 2:3]), np.sin(q[:, 2:3])
    ux = limbs[:, 2] * cg - limbs[:, 3] * sg
    uy = limbs[:, 2] * sg + limbs[:, 3] * cg
    rx = q[:, 0:1] + ux - bx
    ry = q[:, 1:2] + uy - by
    jac = np.stack([rx, ry, ry * ux - rx * uy], axis=-1)  # (N, limb, dof)
    res = 0.5 * (rx * rx + ry * ry - l2_sq)
    return np.asarray(np.linalg.solve(jac, res[..., None])[..., 0], dtype=np.float64)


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
