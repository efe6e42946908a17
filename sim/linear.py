"""Linear kinematics of the stage: the constant-Jacobian maps of eq. 1–3 and eq. 5.

Every map is vectorised over the last axis: an input of shape (..., 3) gives (..., 3).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from sim import paper
from sim.types import FloatArray

JacobianName = Literal["theoretical", "experimental"]
JACOBIAN_NAMES: tuple[JacobianName, ...] = ("theoretical", "experimental")

LEVER_ARM_MM = 3.497  # d in ΔθA = −Δl/d (DESIGN.md: the PZT pushes lever i at this arm)


def named_jacobian(name: JacobianName) -> FloatArray:
    """Eq. 3 ("theoretical") or eq. 5 ("experimental"); rows x, y (µm/µm), γ (µrad/µm)."""
    if name == "theoretical":
        return paper.JACOBIAN_THEORETICAL
    if name == "experimental":
        return paper.JACOBIAN_EXPERIMENTAL
    raise ValueError(f"unknown jacobian {name!r}; expected one of {JACOBIAN_NAMES}")


def _as_vectors(values: ArrayLike, what: str) -> FloatArray:
    a = np.asarray(values, dtype=np.float64)
    if a.shape[-1:] != (3,):
        raise ValueError(f"{what} must have shape (..., 3), got {a.shape}")
    if not np.isfinite(a).all():  # the method: np.all's wrapper costs µs on a 3-vector
        raise ValueError(f"{what} must be finite")
    return a


@dataclass(frozen=True)
class LinearKinematics:
    """Forward and inverse maps of a constant Jacobian (eq. 3: pose = J Δl)."""

    jacobian: FloatArray
    inverse_jacobian: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        j = np.array(self.jacobian, dtype=np.float64)
        if j.shape != (3, 3) or not np.all(np.isfinite(j)):
            raise ValueError("jacobian must be a finite 3x3 matrix")
        if abs(np.linalg.det(j)) < 1e-12:
            raise ValueError("jacobian is singular")
        j.setflags(write=False)
        inv = np.linalg.inv(j)
        inv.setflags(write=False)
        object.__setattr__(self, "jacobian", j)
        object.__setattr__(self, "inverse_jacobian", inv)

    @classmethod
    def named(cls, name: JacobianName) -> LinearKinematics:
        return cls(named_jacobian(name))

    def forward(self, l_um: ArrayLike) -> FloatArray:
        """Eq. 3: (Δx µm, Δy µm, Δγ µrad) from actuator extensions (µm), shape (..., 3)."""
        return _as_vectors(l_um, "l_um") @ self.jacobian.T

    def inverse(self, pose: ArrayLike) -> FloatArray:
        """Inverse of eq. 3: actuator extensions (µm) for poses (x µm, y µm, γ µrad)."""
        return _as_vectors(pose, "pose") @ self.inverse_jacobian.T


def hinge_increments_urad(l_um: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Eq. 1–2 and ΔθA = −Δl/d: hinge rotations (ΔθA, ΔθB, ΔθC) in µrad, each (..., 3)."""
    ext_um = _as_vectors(l_um, "l_um")
    theta_a = -1e3 * ext_um / LEVER_ARM_MM  # µm / mm = mrad; ×1e3 gives µrad
    theta_b = ext_um @ paper.THETA_B_URAD_PER_UM.T
    theta_c = ext_um @ paper.THETA_C_URAD_PER_UM.T
    return theta_a, theta_b, theta_c
