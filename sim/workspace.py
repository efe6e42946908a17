"""Reachable workspace of a constant-Jacobian stage: the image of the actuator box.

With pose = J Δl and each Δl_i in [lo, hi], the workspace is a parallelepiped whose
vertices are the images of the box's 8 corners (eq. 3 / eq. 5 applied to the corners).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from sim.linear import LinearKinematics
from sim.types import FloatArray, Pose

_CORNERS = np.array(list(itertools.product((0.0, 1.0), repeat=3)))
# The box's 12 edges as pairs of corner indices differing in exactly one coordinate.
_EDGES = [
    (i, j)
    for i, j in itertools.combinations(range(8), 2)
    if np.count_nonzero(_CORNERS[i] != _CORNERS[j]) == 1
]


@dataclass(frozen=True)
class StrokeRange:
    """Allowed extension of every PZT, µm (the same range for all three)."""

    min_um: float
    max_um: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.min_um) and np.isfinite(self.max_um)):
            raise ValueError("stroke range must be finite")
        if not self.max_um > self.min_um:
            raise ValueError("require max_um > min_um")

    def corners_um(self) -> FloatArray:
        """The 8 corners of the actuator box, shape (8, 3)."""
        corners: FloatArray = self.min_um + _CORNERS * (self.max_um - self.min_um)
        return corners


# Commandable extension per PZT: with eq. 5, 0…10 µm on all three gives γ = −765 µrad,
# the paper's quoted workspace, and every point of Table II (γ down to −690 µrad).
DEFAULT_STROKE = StrokeRange(0.0, 10.0)


@dataclass(frozen=True)
class Extremes:
    """Per-DOF extremes of the workspace: (min, max) pairs."""

    x_um: tuple[float, float]
    y_um: tuple[float, float]
    gamma_urad: tuple[float, float]


@dataclass(frozen=True)
class Violation:
    """One actuator outside its stroke: which one (1-based), which limit, by how much."""

    actuator: int
    limit: Literal["min", "max"]
    limit_um: float
    required_um: float

    @property
    def excess_um(self) -> float:
        return abs(self.required_um - self.limit_um)

    def describe(self) -> str:
        word = "above" if self.limit == "max" else "below"
        return (
            f"PZT{self.actuator} would need {self.required_um:.3f} µm, "
            f"{self.excess_um:.3f} µm {word} its {self.limit} of {self.limit_um:g} µm"
        )


@dataclass(frozen=True)
class Reachability:
    """Result of a dry-run check of a pose (as PI's VMO?)."""

    pose: Pose
    l_um: tuple[float, float, float]
    violations: tuple[Violation, ...]

    @property
    def reachable(self) -> bool:
        return not self.violations

    @property
    def limiting(self) -> Violation | None:
        """The worst violation, or None when reachable."""
        return max(self.violations, key=lambda v: v.excess_um, default=None)


def extremes(kin: LinearKinematics, stroke: StrokeRange) -> Extremes:
    """Per-DOF extremes: a linear map of a box takes its extremes at the corners."""
    v = kin.forward(stroke.corners_um())
    lo, hi = v.min(axis=0), v.max(axis=0)
    return Extremes(
        x_um=(float(lo[0]), float(hi[0])),
        y_um=(float(lo[1]), float(hi[1])),
        gamma_urad=(float(lo[2]), float(hi[2])),
    )


def check(
    kin: LinearKinematics, stroke: StrokeRange, pose: Pose, tol_um: float = 1e-9
) -> Reachability:
    """Inverse map the pose and name every actuator that leaves its stroke."""
    return check_extensions(stroke, pose, kin.inverse(np.asarray(pose, dtype=np.float64)), tol_um)


def check_extensions(
    stroke: StrokeRange, pose: Pose, l_um: ArrayLike, tol_um: float = 1e-9
) -> Reachability:
    """The reachability of a pose whose actuators need ``l_um`` (µm): every extension
    outside the stroke, by more than tol_um, named with its limit."""
    e0, e1, e2 = (float(v) for v in np.asarray(l_um, dtype=np.float64).reshape(3))
    if not (math.isfinite(e0) and math.isfinite(e1) and math.isfinite(e2)):
        raise ValueError("actuator extensions must be finite")
    violations: list[Violation] = []
    for i, li in enumerate((e0, e1, e2), start=1):
        if li > stroke.max_um + tol_um:
            violations.append(Violation(i, "max", stroke.max_um, li))
        elif li < stroke.min_um - tol_um:
            violations.append(Violation(i, "min", stroke.min_um, li))
    return Reachability(pose, (e0, e1, e2), tuple(violations))


def section_xy_um(kin: LinearKinematics, stroke: StrokeRange, gamma_urad: float) -> FloatArray:
    """Reachable x-y polygon at a fixed γ: the parallelepiped cut by the plane γ = const.

    Returns the polygon's vertices in counter-clockwise order, shape (k, 2), k in 3…6;
    an empty (0, 2) array when γ lies outside the workspace.
    """
    if not np.isfinite(gamma_urad):
        raise ValueError("gamma_urad must be finite")
    v = kin.forward(stroke.corners_um())
    points: list[FloatArray] = []
    for i, j in _EDGES:
        gi, gj = v[i, 2], v[j, 2]
        if (gi - gamma_urad) * (gj - gamma_urad) > 0 or gi == gj:
            continue
        t = (gamma_urad - gi) / (gj - gi)
        points.append(v[i, :2] + t * (v[j, :2] - v[i, :2]))
    if len(points) < 3:
        return np.empty((0, 2))
    p = np.unique(np.round(np.array(points), 12), axis=0)
    if len(p) < 3:
        return np.empty((0, 2))
    centre = p.mean(axis=0)
    order = np.argsort(np.arctan2(p[:, 1] - centre[1], p[:, 0] - centre[0]))
    return np.asarray(p[order], dtype=np.float64)
