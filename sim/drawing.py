"""Where to draw every part of the 3RRR stage, with its deflection exaggerated.

The real deflections (µm, µrad) are invisible at the stage's size (tens of mm), so the
drawing scales the platform pose by a factor k: x, y and γ are multiplied by k, and the
linkage is solved by the exact loop closure (``sim.geometry.inverse``) at that scaled
pose. Every link therefore keeps its length, every chain A→B→C meets its platform
corner, and the hinge rotations are k times the true ones to first order (exactly so
as k·θ → 0). At k = 1 the drawing is the true geometry. When k·pose leaves the
linkage's reach the factor is lowered (bisection) to the largest one that still closes.

The clicked base-plane point maps back to a pose through the same k: the platform
centre is drawn at k·(x, y), so a click at (X, Y) mm asks for (1000·X/k, 1000·Y/k) µm.
All positions are in mm in the stage frame (platform centre at rest at the origin).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from sim.geometry import DEFAULT_GEOMETRY, Geometry, hinge_angles, inverse
from sim.types import FloatArray, Pose

EXAGGERATION_MIN = 1.0
EXAGGERATION_MAX = 5000.0
# A 10 µm move becomes 3 mm: a tenth of the platform's radius, plainly visible.
EXAGGERATION_DEFAULT = 300.0
# Tokin AE0505D16: a 5 mm × 5 mm stack about 20 mm long.
PZT_LENGTH_MM = 20.0
PZT_WIDTH_MM = 5.0

_UM_PER_MM = 1e3
_URAD_PER_RAD = 1e6
_BISECTION_STEPS = 40


@dataclass(frozen=True)
class StageDrawing:
    """Positions (mm) of every drawn part; arrays are indexed by limb (row) first.

    ``hinge_drawn_urad`` and ``hinge_true_urad`` are (3, 3): rows limbs, columns A, B, C.
    """

    exaggeration: float  # the factor actually drawn (≤ the one asked for)
    centre_mm: FloatArray  # (2,) platform centre
    gamma_rad: float  # drawn platform rotation
    a_mm: FloatArray  # (3, 2) hinge A: the lever pivot, fixed to the base
    b_mm: FloatArray  # (3, 2) hinge B
    c_mm: FloatArray  # (3, 2) hinge C: the platform's corners
    contact_mm: FloatArray  # (3, 2) where the PZT pushes the lever (arm d behind A)
    pzt_base_mm: FloatArray  # (3, 2) the fixed end of each PZT stack
    hinge_drawn_urad: FloatArray
    hinge_true_urad: FloatArray

    def link_segments_mm(self) -> FloatArray:
        """Lever arm contact→A, link A→B and link B→C of each limb: shape (9, 2, 2)."""
        segs = [
            pair
            for i in range(3)
            for pair in (
                (self.contact_mm[i], self.a_mm[i]),
                (self.a_mm[i], self.b_mm[i]),
                (self.b_mm[i], self.c_mm[i]),
            )
        ]
        return np.array(segs, dtype=np.float64)


def _check_factor(k: float) -> float:
    k = float(k)
    if not (math.isfinite(k) and k > 0):
        raise ValueError("require a finite exaggeration k > 0")
    return k


def scaled_pose(pose: Pose, k: float) -> Pose:
    """The pose drawn for a true pose: every component multiplied by k (µm, µrad)."""
    k = _check_factor(k)
    return Pose(pose.x_um * k, pose.y_um * k, pose.gamma_urad * k)


def reachable_factor(pose: Pose, k: float, geometry: Geometry = DEFAULT_GEOMETRY) -> float:
    """Largest factor ≤ k at which the linkage still closes around k·pose (bisection)."""
    k = _check_factor(k)
    if _closes(scaled_pose(pose, k), geometry):
        return k
    lo, hi = 0.0, k  # the rest pose (factor 0) always closes
    for _ in range(_BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        if _closes(scaled_pose(pose, mid), geometry):
            lo = mid
        else:
            hi = mid
    return lo


def _closes(pose: Pose, geometry: Geometry) -> bool:
    try:
        inverse(pose, geometry)
    except ValueError:
        return False
    return True


def _rotate(v: FloatArray, angle_rad: float) -> FloatArray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def _hinge_matrix(pose: Pose, geometry: Geometry) -> FloatArray:
    """Exact hinge rotations (µrad) of the rigid linkage holding the platform at pose."""
    h = hinge_angles(inverse(pose, geometry), pose, geometry)
    return np.array([h.theta_a_urad, h.theta_b_urad, h.theta_c_urad], dtype=np.float64).T


def draw(pose: Pose, k: float, geometry: Geometry = DEFAULT_GEOMETRY) -> StageDrawing:
    """Positions of hinges, levers, links, PZT stacks and platform for pose exaggerated by k.

    The linkage is the exact PRBM loop closure (paper section 3) at the scaled pose.
    """
    if not all(math.isfinite(v) for v in pose):
        raise ValueError("pose must be finite")
    g = geometry
    k_eff = reachable_factor(pose, k, g)
    drawn = scaled_pose(pose, k_eff) if k_eff > 0 else Pose(0.0, 0.0, 0.0)
    hinge_drawn = _hinge_matrix(drawn, g)
    theta_a_rad = hinge_drawn[:, 0] / _URAD_PER_RAD
    gamma_rad = drawn.gamma_urad / _URAD_PER_RAD
    centre = np.array([drawn.x_um, drawn.y_um]) / _UM_PER_MM
    a, b, c, contact, base = [], [], [], [], []
    for limb, th in zip(g.limbs, theta_a_rad, strict=True):
        a_i = np.array(limb.a_mm)
        a.append(a_i)
        b.append(
            a_i
            + g.ab_length_mm
            * np.array([math.cos(limb.ab_angle_rad + th), math.sin(limb.ab_angle_rad + th)])
        )
        c.append(centre + _rotate(np.array(limb.c_mm), gamma_rad))
        # The lever's short arm points back from A, away from B; the stack pushes it
        # square to that arm, so an extension turns the lever clockwise (ΔθA = −Δl/d).
        back = np.array([-math.cos(limb.ab_angle_rad), -math.sin(limb.ab_angle_rad)])
        contact.append(a_i + g.lever_arm_mm * _rotate(back, th))
        push = _rotate(back, -math.pi / 2)
        base.append(a_i + g.lever_arm_mm * back - PZT_LENGTH_MM * push)
    return StageDrawing(
        exaggeration=k_eff,
        centre_mm=centre,
        gamma_rad=gamma_rad,
        a_mm=np.array(a),
        b_mm=np.array(b),
        c_mm=np.array(c),
        contact_mm=np.array(contact),
        pzt_base_mm=np.array(base),
        hinge_drawn_urad=hinge_drawn,
        hinge_true_urad=_hinge_matrix(pose, g),
    )


def platform_transform(pose: Pose, k: float) -> tuple[FloatArray, FloatArray]:
    """T_world_platform of the drawn platform: (position mm (2,), quaternion wxyz (4,)).

    Used for the ghost setpoint and the measured pose, which are drawn as rigid
    triangles without their linkage (so no reach limit applies).
    """
    drawn = scaled_pose(pose, k)
    half = 0.5 * drawn.gamma_urad / _URAD_PER_RAD
    position = np.array([drawn.x_um, drawn.y_um]) / _UM_PER_MM
    return position, np.array([math.cos(half), 0.0, 0.0, math.sin(half)])


def platform_corners_mm(geometry: Geometry = DEFAULT_GEOMETRY) -> FloatArray:
    """The platform's corners (the C joints) at rest in the platform frame, (3, 2) mm."""
    return np.array([limb.c_mm for limb in geometry.limbs], dtype=np.float64)


def outline_mm(polygon_um: ArrayLike, k: float) -> FloatArray:
    """A reachable x-y polygon (µm, (n, 2)) drawn at scale k: closed segments (n, 2, 2) mm."""
    k = _check_factor(k)
    p = np.asarray(polygon_um, dtype=np.float64).reshape(-1, 2) * (k / _UM_PER_MM)
    if len(p) < 2:
        return np.empty((0, 2, 2))
    return np.stack([p, np.roll(p, -1, axis=0)], axis=1)


def path_mm(xy_um: ArrayLike, k: float) -> FloatArray:
    """A scan path (µm, (n, 2), in order) drawn at scale k as open segments (n - 1, 2, 2) mm:
    the same map from stage µm to scene mm as the outline and the platform."""
    k = _check_factor(k)
    p = np.asarray(xy_um, dtype=np.float64).reshape(-1, 2) * (k / _UM_PER_MM)
    if len(p) < 2:
        return np.empty((0, 2, 2))
    return np.stack([p[:-1], p[1:]], axis=1)


def ray_to_plane_mm(
    origin: ArrayLike, direction: ArrayLike, z_mm: float = 0.0
) -> tuple[float, float] | None:
    """Where a click ray (scene mm) meets the plane z = z_mm; None if it never does."""
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    if not (np.all(np.isfinite(o)) and np.all(np.isfinite(d))) or abs(d[2]) < 1e-12:
        return None
    t = (z_mm - o[2]) / d[2]
    if t <= 0:
        return None
    return float(o[0] + t * d[0]), float(o[1] + t * d[1])


def click_to_pose(point_mm: tuple[float, float], k: float, gamma_urad: float) -> Pose:
    """Inverse of the drawing's scale: a base-plane point (mm) to the pose whose
    platform centre is drawn there, γ given (µrad)."""
    k = _check_factor(k)
    x_mm, y_mm = point_mm
    if not (math.isfinite(x_mm) and math.isfinite(y_mm) and math.isfinite(gamma_urad)):
        raise ValueError("point and gamma must be finite")
    return Pose(x_mm * _UM_PER_MM / k, y_mm * _UM_PER_MM / k, float(gamma_urad))


def diverging_rgb(value: float, scale: float) -> tuple[int, int, int]:
    """Blue (−scale) through light grey (0) to red (+scale), for signed hinge rotations."""
    t = max(-1.0, min(1.0, value / scale)) if scale > 0 else 0.0
    grey = np.array([215.0, 215.0, 215.0])
    end = np.array([215.0, 40.0, 40.0]) if t >= 0 else np.array([40.0, 90.0, 220.0])
    c = grey + abs(t) * (end - grey)
    return int(c[0]), int(c[1]), int(c[2])


def extension_rgb(l_um: float, stroke_um: tuple[float, float]) -> tuple[int, int, int]:
    """PZT stack colour by extension across its stroke: dark blue, through amber, to red."""
    lo, hi = stroke_um
    t = max(0.0, min(1.0, (l_um - lo) / (hi - lo)))
    stops = np.array([[40.0, 60.0, 160.0], [240.0, 180.0, 40.0], [220.0, 30.0, 30.0]])
    seg = min(int(t * 2), 1)
    u = t * 2 - seg
    c = stops[seg] + u * (stops[seg + 1] - stops[seg])
    return int(c[0]), int(c[1]), int(c[2])
