"""Figure 5: PZT i extended 0…10 µm in 1 µm steps, the others held at 0.

The result is a list of named curves, one per model, so a later model (the simulated
"measured" stage, a calibrated Jacobian) joins the figure by appending a ``CurveSpec``
to the list passed to ``sweep`` (or a ready ``Curve`` through ``SweepResult.with_curve``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim import paper
from sim.geometry import DEFAULT_GEOMETRY, Geometry, forward_many
from sim.linear import LinearKinematics
from sim.types import FloatArray

# A model maps actuator extensions (N, 3) in µm to poses (N, 3): x µm, y µm, γ µrad.
PoseModel = Callable[[FloatArray], FloatArray]

_MAX_STEPS = 100_000


@dataclass(frozen=True)
class CurveSpec:
    """A model to sweep: ``name`` is the key in JSON, ``label`` the legend text."""

    name: str
    label: str
    model: PoseModel


@dataclass(frozen=True)
class Curve:
    """One model's response along the sweep: x (µm), y (µm), γ (µrad) per step."""

    name: str
    label: str
    x_um: tuple[float, ...]
    y_um: tuple[float, ...]
    gamma_urad: tuple[float, ...]

    @classmethod
    def from_poses(cls, name: str, label: str, poses: FloatArray) -> Curve:
        p = np.asarray(poses, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
            raise ValueError(f"curve {name!r}: poses must be a finite (N, 3) array")
        return cls(
            name, label, tuple(p[:, 0].tolist()), tuple(p[:, 1].tolist()), tuple(p[:, 2].tolist())
        )

    def poses(self) -> FloatArray:
        """The curve as an (N, 3) array of (x µm, y µm, γ µrad)."""
        return np.column_stack([self.x_um, self.y_um, self.gamma_urad])

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "label": self.label,
            "x_um": list(self.x_um),
            "y_um": list(self.y_um),
            "gamma_urad": list(self.gamma_urad),
        }


@dataclass(frozen=True)
class SweepResult:
    """Figure 5's data: the driven PZT, its extensions (µm) and one curve per model."""

    pzt: int
    stroke_um: float
    step_um: float
    l_um: tuple[float, ...]
    curves: tuple[Curve, ...]

    def with_curve(self, curve: Curve) -> SweepResult:
        """This result with one more curve (same length as the sweep, a new name)."""
        if len(curve.x_um) != len(self.l_um):
            raise ValueError(
                f"curve {curve.name!r} has {len(curve.x_um)} points, not {len(self.l_um)}"
            )
        if curve.name in {c.name for c in self.curves}:
            raise ValueError(f"duplicate curve name {curve.name!r}")
        return SweepResult(self.pzt, self.stroke_um, self.step_um, self.l_um, (*self.curves, curve))

    def curve(self, name: str) -> Curve:
        for c in self.curves:
            if c.name == name:
                return c
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        return {
            "pzt": self.pzt,
            "stroke_um": self.stroke_um,
            "step_um": self.step_um,
            "l_um": list(self.l_um),
            "curves": [c.to_dict() for c in self.curves],
        }


def extension_steps_um(stroke_um: float, step_um: float) -> FloatArray:
    """0, step, 2·step, … up to and including stroke_um (µm), as in Figure 5 and Table I."""
    if not (math.isfinite(stroke_um) and stroke_um > 0):
        raise ValueError("require a finite stroke_um > 0")
    if not (math.isfinite(step_um) and step_um > 0):
        raise ValueError("require a finite step_um > 0")
    n = math.floor(stroke_um / step_um + 1e-9)
    if n > _MAX_STEPS:
        raise ValueError(f"require at most {_MAX_STEPS} steps (stroke_um / step_um)")
    steps = step_um * np.arange(n + 1, dtype=np.float64)
    if stroke_um - steps[-1] > 1e-9 * stroke_um:
        steps = np.append(steps, stroke_um)
    return np.minimum(steps, stroke_um)


def single_pzt_inputs_um(pzt: int, extensions_um: FloatArray) -> FloatArray:
    """Actuator vectors (N, 3), µm: PZT ``pzt`` (1-based) at each extension, the others 0."""
    if pzt not in (1, 2, 3):
        raise ValueError(f"pzt must be 1, 2 or 3, got {pzt}")
    l_um = np.zeros((len(extensions_um), 3))
    l_um[:, pzt - 1] = extensions_um
    return l_um


def default_curves(geometry: Geometry = DEFAULT_GEOMETRY) -> list[CurveSpec]:
    """Figure 5's model curves: the exact loop closure and the linear model of eq. 3."""
    eq3 = LinearKinematics(paper.JACOBIAN_THEORETICAL)
    return [
        CurveSpec(
            "nonlinear",
            "non-linear (exact loop closure)",
            lambda l_um: forward_many(l_um, geometry),
        ),
        CurveSpec("linear_eq3", "linear model, eq. 3", eq3.forward),
    ]


def sweep(
    pzt: int,
    stroke_um: float = paper.FIGURE5_STROKE_UM,
    step_um: float = paper.FIGURE5_STEP_UM,
    curves: Sequence[CurveSpec] | None = None,
) -> SweepResult:
    """Pose of every model as PZT ``pzt`` extends 0…stroke_um (Figure 5), x/y µm, γ µrad."""
    ext = extension_steps_um(stroke_um, step_um)
    l_um = single_pzt_inputs_um(pzt, ext)
    specs = default_curves() if curves is None else list(curves)
    result = SweepResult(pzt, float(stroke_um), float(step_um), tuple(ext.tolist()), ())
    for spec in specs:
        result = result.with_curve(Curve.from_poses(spec.name, spec.label, spec.model(l_um)))
    return result
