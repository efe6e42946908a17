"""Table I: maximum |linear − non-linear| difference with each PZT extended alone.

Each PZT is stepped 0…S in 1 µm steps with the others at 0; the exact loop closure
(``sim.geometry``) is compared with a constant-Jacobian model. The paper's Δγ of 2.20 µrad
(and its 0.305 %) comes out for S = 12 µm; see docs/kinematics.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from sim import paper
from sim.experiments.sweep import extension_steps_um, single_pzt_inputs_um
from sim.geometry import DEFAULT_GEOMETRY, Geometry, forward_many, linearise
from sim.types import FloatArray

# "linearised": the geometry's own linearisation at rest, so the difference is the pure
# non-linearity. "eq3": the paper's printed eq. 3, whose 4-digit rounding adds a linear
# error of up to 0.0027 µm/µm, i.e. ~30 nm over 12 µm, as large as the effect itself.
LinearModelName = Literal["linearised", "eq3"]
LINEAR_MODEL_NAMES: tuple[LinearModelName, ...] = ("linearised", "eq3")
TABLE1_STROKE_UM = 12.0  # the stroke that reproduces the paper's Δγ = 2.20 µrad


@dataclass(frozen=True)
class Table1Row:
    """Max differences for one PZT: x, y (nm), |(Δx, Δy)| (nm), γ (µrad) and γ in %.

    ``dgamma_percent`` is relative to |γ| of the non-linear model at full stroke, which is
    how the paper's percent column for Δγ (0.305) works out.
    """

    pzt: int
    dx_nm: float
    dy_nm: float
    dxy_nm: float
    dgamma_urad: float
    dgamma_percent: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "pzt": self.pzt,
            "dx_nm": self.dx_nm,
            "dy_nm": self.dy_nm,
            "dgamma_urad": self.dgamma_urad,
            "dxy_nm": self.dxy_nm,
            "dgamma_percent": self.dgamma_percent,
        }


@dataclass(frozen=True)
class Table1Result:
    stroke_um: float
    step_um: float
    linear_model: LinearModelName
    rows: tuple[Table1Row, Table1Row, Table1Row]

    def to_dict(self) -> dict[str, Any]:
        return {
            "stroke_um": self.stroke_um,
            "step_um": self.step_um,
            "linear_model": self.linear_model,
            "rows": [r.to_dict() for r in self.rows],
        }


def linear_jacobian(name: LinearModelName, geometry: Geometry = DEFAULT_GEOMETRY) -> FloatArray:
    """The linear model's Jacobian: rows x, y (µm/µm), γ (µrad/µm)."""
    if name == "linearised":
        return linearise(geometry)[0]
    if name == "eq3":
        return paper.JACOBIAN_THEORETICAL
    raise ValueError(f"unknown linear model {name!r}; expected one of {LINEAR_MODEL_NAMES}")


def _row(pzt: int, ext_um: FloatArray, jac: FloatArray, geometry: Geometry) -> Table1Row:
    l_um = single_pzt_inputs_um(pzt, ext_um)
    exact = forward_many(l_um, geometry)
    diff = np.abs(exact - l_um @ jac.T)
    return Table1Row(
        pzt=pzt,
        dx_nm=float(diff[:, 0].max() * 1e3),
        dy_nm=float(diff[:, 1].max() * 1e3),
        dxy_nm=float(np.hypot(diff[:, 0], diff[:, 1]).max() * 1e3),
        dgamma_urad=float(diff[:, 2].max()),
        dgamma_percent=float(100.0 * diff[:, 2].max() / abs(exact[-1, 2])),
    )


def table1(
    stroke_um: float = TABLE1_STROKE_UM,
    step_um: float = paper.FIGURE5_STEP_UM,
    linear_model: LinearModelName = "linearised",
    geometry: Geometry = DEFAULT_GEOMETRY,
) -> Table1Result:
    """Table I: per PZT, max |linear − exact| over 0…stroke_um; x, y in nm, γ in µrad."""
    ext = extension_steps_um(stroke_um, step_um)
    jac = linear_jacobian(linear_model, geometry)
    r1, r2, r3 = (_row(p, ext, jac, geometry) for p in (1, 2, 3))
    return Table1Result(float(stroke_um), float(step_um), linear_model, (r1, r2, r3))
