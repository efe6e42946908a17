"""Whether a kinematic model can control this stage over the stroke in use, judged before it is
applied: by what it does at the corners of the actuator box, not by its fit.

The feed-forward drives the PZTs by the model's inverse; the real stage answers with its own
Jacobian, near eq. 5's (the paper's measured one). At extensions l the outer loop then sees
the pose respond through M = J₅ · J(l)⁻¹, with J(l) the model's local Jacobian. The
controller's stability check (``ControllerConfig.mismatch_ratio``) assumes every eigenvalue of
M within ``1 ± mismatch``; a model outside that anywhere in the box would make the correction
diverge (a sign-flipped row puts an eigenvalue near −1; a Jacobian scaled by 1e300 one near
0). The model's exact inverse must also converge and return to l at every such point (a
quadratic fitted on a tiny box fails both when extrapolated over the stroke).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim.models import KinematicModel
from sim.types import FloatArray
from sim.workspace import StrokeRange

ROUND_TRIP_UM = 1e-6  # |inverse(forward(l)) − l| allowed at each point (µm)
GRID = 3  # points per actuator axis: the box's corners, edge midpoints and centre


@dataclass(frozen=True)
class Unfit:
    """Why a model is refused, at the worst point of the box."""

    l_um: tuple[float, float, float]
    reason: str

    def describe(self) -> str:
        l1, l2, l3 = self.l_um
        return f"at PZT extensions ({l1:g}, {l2:g}, {l3:g}) µm: {self.reason}"


def box_points(stroke: StrokeRange, n: int = GRID) -> FloatArray:
    """A grid of n³ extensions spanning the actuator box (µm), corners included."""
    axis = np.linspace(stroke.min_um, stroke.max_um, n)
    return np.array(list(itertools.product(axis, axis, axis)), dtype=np.float64)


def mismatch_eigenvalues(reference: FloatArray, local: FloatArray) -> NDArray[np.complex128]:
    """Eigenvalues of M = J_ref · J(l)⁻¹, how the stage answers the model's feed-forward."""
    return np.asarray(np.linalg.eigvals(reference @ np.linalg.inv(local)), dtype=np.complex128)


def judge(
    model: KinematicModel, stroke: StrokeRange, reference: FloatArray, mismatch: float
) -> Unfit | None:
    """The first reason ``model`` cannot control a stage whose Jacobian is ``reference``
    over ``stroke`` (see the module docstring), None when it can.

    Parameters
    ----------
    model : KinematicModel
        The model to apply (``sim.models``).
    stroke : StrokeRange
        The actuator box in use (µm).
    reference : (3, 3) array
        The stage's Jacobian to hold it to: eq. 5.
    mismatch : float
        Allowed distance of every eigenvalue of J_ref · J(l)⁻¹ from 1.
    """
    if not 0 < mismatch < 1:
        raise ValueError("require 0 < mismatch < 1")
    worst: tuple[float, Unfit] | None = None
    for l_um in box_points(stroke):
        here = (float(l_um[0]), float(l_um[1]), float(l_um[2]))
        local = np.asarray(model.jacobian_at(l_um), dtype=np.float64)
        if not np.all(np.isfinite(local)) or np.linalg.cond(local) > 1e8:
            return Unfit(here, "its Jacobian there is singular or not finite")
        eig = mismatch_eigenvalues(reference, local)
        off = float(np.max(np.abs(eig - 1.0)))
        if off > mismatch and (worst is None or off > worst[0]):
            e = eig[np.argmax(np.abs(eig - 1.0))]
            gain = f"{e.real:.3g}" if abs(e.imag) < 1e-9 else f"{e.real:.3g}{e.imag:+.3g}j"
            why = (
                f"the stage would answer its feed-forward with a gain of {gain} (an "
                f"eigenvalue of J5·J⁻¹), outside 1 ± {mismatch:g}: the closed-loop "
                "correction would not converge"
            )
            worst = (off, Unfit(here, why))
        if worst is None:
            fault = _round_trip(model, l_um)
            if fault is not None:
                return Unfit(here, fault)
    return None if worst is None else worst[1]


def _round_trip(model: KinematicModel, l_um: FloatArray) -> str | None:
    """Why the model's exact inverse does not bring its own forward pose back to l, if not."""
    pose = np.asarray(model.forward(l_um), dtype=np.float64)
    try:
        back = np.asarray(model.inverse(pose), dtype=np.float64)
    except ValueError as exc:
        return f"its exact inverse fails ({exc})"
    err = float(np.max(np.abs(back - l_um)))
    if not err <= ROUND_TRIP_UM:
        return f"its exact inverse returns {err:.3g} µm from where it started"
    return None
