"""Section 6's reachable workspace: x, y, γ extremes of the actuator box's image.

The paper quotes ±14 µm, ±13 µm and −765 µrad "when the input displacement of PZTs is from
0 to 7 µm". With eq. 5 those figures come out for a 0…10 µm stroke, not 0…7 µm
(``stroke_for_quoted_gamma_um`` solves for it): see docs/kinematics.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sim import paper
from sim.linear import JacobianName, LinearKinematics, named_jacobian
from sim.workspace import StrokeRange, extremes


@dataclass(frozen=True)
class WorkspaceResult:
    """Per-DOF extremes of the reachable workspace for one stroke range and Jacobian."""

    stroke_um: tuple[float, float]
    jacobian: JacobianName
    x_um: tuple[float, float]
    y_um: tuple[float, float]
    gamma_urad: tuple[float, float]

    def to_dict(self) -> dict[str, Any]:
        return {
            "stroke_um": list(self.stroke_um),
            "jacobian": self.jacobian,
            "x_um": list(self.x_um),
            "y_um": list(self.y_um),
            "gamma_urad": list(self.gamma_urad),
        }


def workspace(
    stroke_max_um: float = 10.0,
    stroke_min_um: float = 0.0,
    jacobian: JacobianName = "experimental",
) -> WorkspaceResult:
    """Workspace extremes (µm, µm, µrad) of pose = J Δl over Δl_i in [min, max] µm (eq. 3/5)."""
    stroke = StrokeRange(stroke_min_um, stroke_max_um)
    ext = extremes(LinearKinematics.named(jacobian), stroke)
    return WorkspaceResult(
        stroke_um=(float(stroke.min_um), float(stroke.max_um)),
        jacobian=jacobian,
        x_um=ext.x_um,
        y_um=ext.y_um,
        gamma_urad=ext.gamma_urad,
    )


def stroke_for_quoted_gamma_um(jacobian: JacobianName = "experimental") -> float:
    """Stroke S (µm) at which 0…S reaches the quoted γ extreme of −765 µrad.

    γ is most negative with every PZT fully extended (all γ entries of J are negative),
    so γ_min = S·Σ_j J_γj and S = −765 / Σ_j J_γj.
    """
    return float(paper.QUOTED_WORKSPACE_GAMMA_URAD / np.sum(named_jacobian(jacobian)[2]))
