"""Kinematic models the console can apply: constant J (eq. 5) and a quadratic map.

A model maps actuator extensions from rest, l (µm), to the pose (x µm, y µm, γ µrad),
``forward``, and back, ``inverse``. The linear model *is* ``sim.linear.LinearKinematics``
(eq. 3 / eq. 5), so everything that reads a Jacobian reads it unchanged. The quadratic
model is the paper's "non-linear model" (section 7's future work) in its simplest form,

    pose_k = Σ_i A_ki l_i + Σ_{i≤j} C_k,ij l_i l_j,

the second-order Taylor expansion of any smooth stage map about rest. Its inverse is
solved exactly by Newton's method; it is unique over the box the model was fitted on
because the construction refuses a model whose quadratic part could fold the map there.
Both serialise to JSON (``to_dict`` / ``model_from_dict``) with a ``kind`` and a version.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike

from sim.linear import LinearKinematics
from sim.types import FloatArray, Pose
from sim.workspace import Reachability, StrokeRange, check_extensions

Triple = tuple[float, float, float]
ModelKind = Literal["linear", "quadratic"]
MODEL_KINDS: tuple[ModelKind, ...] = ("linear", "quadratic")
MODEL_VERSION = 1
# Products l_i l_j (i ≤ j) in the order of the quadratic coefficients' columns.
QUADRATIC_TERMS: tuple[tuple[int, int], ...] = tuple(
    (i, j) for i, j in itertools.combinations_with_replacement(range(3), 2)
)
TERM_NAMES: tuple[str, ...] = tuple(f"l{i + 1}*l{j + 1}" for i, j in QUADRATIC_TERMS)
# Newton stops when |F(l) − pose| ≤ this (µm or µrad) times (1 + |pose|): exact to rounding.
_NEWTON_RTOL = 1e-12
_NEWTON_MAX_ITER = 30
# The quadratic part may change the Jacobian by at most this fraction of J over the box:
# below 1 the map is one-to-one there (the mean-value Jacobian stays invertible).
MAX_FOLD = 0.5


class KinematicModel(Protocol):
    """What the console needs from a model: both maps and a JSON form."""

    kind: ClassVar[ModelKind]

    def forward(self, l_um: ArrayLike) -> FloatArray: ...

    def inverse(self, pose: ArrayLike) -> FloatArray: ...

    def jacobian_at(self, l_um: ArrayLike) -> FloatArray: ...

    def to_dict(self) -> dict[str, Any]: ...


def _matrix(value: Any, shape: tuple[int, ...], what: str) -> FloatArray:
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be numbers of shape {shape}") from exc
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be a finite array of shape {shape}")
    return a


def _vectors(values: ArrayLike, what: str) -> FloatArray:
    a = np.asarray(values, dtype=np.float64)
    if a.shape[-1:] != (3,) or not np.isfinite(a).all():
        raise ValueError(f"{what} must be finite with shape (..., 3), got {a.shape}")
    return a


def _header(kind: ModelKind) -> dict[str, Any]:
    return {"kind": kind, "version": MODEL_VERSION}


@dataclass(frozen=True)
class LinearModel(LinearKinematics):
    """Constant Jacobian (eq. 5): ``LinearKinematics`` with a kind and a JSON form."""

    kind: ClassVar[ModelKind] = "linear"

    def jacobian_at(self, l_um: ArrayLike) -> FloatArray:
        """∂pose/∂l at l: the constant J, broadcast to shape (..., 3, 3)."""
        a = _vectors(l_um, "l_um")
        return np.broadcast_to(self.jacobian, (*a.shape[:-1], 3, 3)).copy()

    def to_dict(self) -> dict[str, Any]:
        return {**_header(self.kind), "jacobian": self.jacobian.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LinearModel:
        return cls(_matrix(d.get("jacobian"), (3, 3), "jacobian"))


def _hessian(quadratic: FloatArray) -> FloatArray:
    """H[k, i, j] = ∂²pose_k/∂l_i∂l_j of the coefficients C[k, term] (3, 6)."""
    h = np.zeros((3, 3, 3))
    for t, (i, j) in enumerate(QUADRATIC_TERMS):
        c = quadratic[:, t]
        if i == j:
            h[:, i, i] = 2.0 * c
        else:
            h[:, i, j] = h[:, j, i] = c
    return h


def _mat_vec(m: tuple[tuple[float, ...], ...], v: Triple) -> Triple:
    return (
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    )


def _solve3(m: list[Triple], b: list[float]) -> Triple:
    """m x = b by Cramer's rule (3x3; m is the non-singular Jacobian of a folded-free map)."""
    (a, bb, c), (d, e, f), (g, h, i) = m
    co = (e * i - f * h, f * g - d * i, d * h - e * g)  # cofactors of the first row
    det = a * co[0] + bb * co[1] + c * co[2]
    x = (b[0] * co[0] + bb * (b[2] * f - b[1] * i) + c * (b[1] * h - b[2] * e)) / det
    y = (a * (b[1] * i - b[2] * f) + b[0] * co[1] + c * (b[2] * d - b[1] * g)) / det
    z = (a * (b[2] * e - b[1] * h) + bb * (b[1] * g - b[2] * d) + b[0] * co[2]) / det
    return (x, y, z)


@dataclass(frozen=True)
class QuadraticModel:
    """Second-order map pose = A l + C (l ⊗ l), valid (one-to-one) over ``box``.

    Parameters
    ----------
    linear : (3, 3) array
        A, rows x (µm/µm), y (µm/µm), γ (µrad/µm): the Jacobian at rest.
    quadratic : (3, 6) array
        C, columns the products ``TERM_NAMES`` (l1², l1 l2, l1 l3, l2², l2 l3, l3²), per µm².
    box : StrokeRange
        Actuator box (µm) the model was fitted on and is guaranteed invertible over.
    """

    kind: ClassVar[ModelKind] = "quadratic"
    linear: FloatArray
    quadratic: FloatArray
    box: StrokeRange
    hessian: FloatArray = field(init=False, repr=False, compare=False)
    _linear_inverse: FloatArray = field(init=False, repr=False, compare=False)
    # The same parameters as plain floats for the scalar one-pose path (inverse_point).
    _rows: tuple[tuple[float, ...], ...] = field(init=False, repr=False, compare=False)
    _inv_rows: tuple[tuple[float, ...], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        a = _matrix(self.linear, (3, 3), "linear")
        c = _matrix(self.quadratic, (3, 6), "quadratic")
        if abs(np.linalg.det(a)) < 1e-12:
            raise ValueError("linear part is singular")
        for name, value in (
            ("linear", a),
            ("quadratic", c),
            ("hessian", _hessian(c)),
            ("_linear_inverse", np.linalg.inv(a)),
        ):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        rows = tuple(tuple(float(v) for v in np.r_[a[k], c[k]]) for k in range(3))
        object.__setattr__(self, "_rows", rows)
        inv_rows = tuple(tuple(float(v) for v in r) for r in self._linear_inverse)
        object.__setattr__(self, "_inv_rows", inv_rows)
        fold = self.fold()
        if not fold < MAX_FOLD:
            raise ValueError(
                f"quadratic part changes the Jacobian by {fold:.2f} of J over the box "
                f"{self.box.min_um:g}…{self.box.max_um:g} µm (limit {MAX_FOLD}): "
                "the inverse would not be unique"
            )

    def fold(self) -> float:
        """max over the box of ‖A⁻¹ (∂F/∂l − A)‖₂: the quadratic part's relative size.

        ∂F/∂l − A = H·l is linear in l, so its norm is largest at a corner of the box
        (and rest, l = 0, is a corner or inside). F(a) − F(b) = ∂F/∂l((a + b)/2) (a − b)
        exactly, ∂F/∂l being affine; below 1, that matrix is invertible for every a, b in
        the box, so F is one-to-one there and Newton's iteration is well-posed.
        """
        corners = np.vstack([self.box.corners_um(), np.zeros((1, 3))])
        dev = np.einsum("kij,nj->nki", self.hessian, corners)
        return float(max(np.linalg.norm(self._linear_inverse @ d, 2) for d in dev))

    def forward(self, l_um: ArrayLike) -> FloatArray:
        """Pose (x µm, y µm, γ µrad) of extensions l (µm), shape (..., 3)."""
        ext = _vectors(l_um, "l_um")
        prods = np.stack([ext[..., i] * ext[..., j] for i, j in QUADRATIC_TERMS], axis=-1)
        return np.asarray(ext @ self.linear.T + prods @ self.quadratic.T, dtype=np.float64)

    def jacobian_at(self, l_um: ArrayLike) -> FloatArray:
        """∂pose/∂l = A + H·l at l, shape (..., 3, 3)."""
        ext = _vectors(l_um, "l_um")
        return np.asarray(self.linear + np.einsum("kij,...j->...ki", self.hessian, ext))

    def inverse(self, pose: ArrayLike) -> FloatArray:
        """Extensions l (µm) with forward(l) = pose, by Newton from the linear inverse.

        Exact to rounding (|F(l) − pose| ≤ 1e-12 (1 + |pose|)); a ValueError if the
        iteration does not converge, which happens only far outside the fitted box.
        """
        p = _vectors(pose, "pose")
        if p.shape == (3,):
            return np.array(self.inverse_point((float(p[0]), float(p[1]), float(p[2]))))
        ext = p @ self._linear_inverse.T
        tol = _NEWTON_RTOL * (1.0 + np.abs(p))
        for _ in range(_NEWTON_MAX_ITER):
            r = self.forward(ext) - p
            if np.all(np.abs(r) <= tol):
                return np.asarray(ext, dtype=np.float64)
            step = np.linalg.solve(self.jacobian_at(ext), r[..., None])[..., 0]
            ext = ext - step
            if not np.all(np.isfinite(ext)):
                break
        raise ValueError("quadratic inverse did not converge: pose far outside the model's box")

    def inverse_point(self, pose: Triple, guess: Triple | None = None) -> Triple:
        """``inverse`` of one pose in scalar Python, warm-started from ``guess`` (e.g. the
        last tick's extensions): the per-tick path, several times faster than numpy at 3x3.
        """
        px, py, pg = (float(v) for v in pose)
        if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pg)):
            raise ValueError("pose must be finite")
        l1, l2, l3 = guess if guess is not None else _mat_vec(self._inv_rows, (px, py, pg))
        tol = [_NEWTON_RTOL * (1.0 + abs(v)) for v in (px, py, pg)]
        target = (px, py, pg)
        for _ in range(_NEWTON_MAX_ITER):
            r, jac = [], []
            for k, (a1, a2, a3, c11, c12, c13, c22, c23, c33) in enumerate(self._rows):
                f = a1 * l1 + a2 * l2 + a3 * l3
                f += c11 * l1 * l1 + c12 * l1 * l2 + c13 * l1 * l3
                f += c22 * l2 * l2 + c23 * l2 * l3 + c33 * l3 * l3
                r.append(f - target[k])
                jac.append(
                    (
                        a1 + 2.0 * c11 * l1 + c12 * l2 + c13 * l3,
                        a2 + c12 * l1 + 2.0 * c22 * l2 + c23 * l3,
                        a3 + c13 * l1 + c23 * l2 + 2.0 * c33 * l3,
                    )
                )
            if abs(r[0]) <= tol[0] and abs(r[1]) <= tol[1] and abs(r[2]) <= tol[2]:
                return (l1, l2, l3)
            d1, d2, d3 = _solve3(jac, r)
            l1, l2, l3 = l1 - d1, l2 - d2, l3 - d3
            if not (math.isfinite(l1) and math.isfinite(l2) and math.isfinite(l3)):
                break
        raise ValueError("quadratic inverse did not converge: pose far outside the model's box")

    def to_dict(self) -> dict[str, Any]:
        return {
            **_header(self.kind),
            "linear": self.linear.tolist(),
            "quadratic": self.quadratic.tolist(),
            "terms": list(TERM_NAMES),
            "box_um": [self.box.min_um, self.box.max_um],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> QuadraticModel:
        if d.get("terms", list(TERM_NAMES)) != list(TERM_NAMES):
            raise ValueError(f"quadratic terms must be {list(TERM_NAMES)}")
        box = _matrix(d.get("box_um"), (2,), "box_um")
        return cls(
            _matrix(d.get("linear"), (3, 3), "linear"),
            _matrix(d.get("quadratic"), (3, 6), "quadratic"),
            StrokeRange(float(box[0]), float(box[1])),
        )


def model_from_dict(d: Any) -> LinearModel | QuadraticModel:
    """The model a ``to_dict`` document describes; a ValueError naming what is wrong."""
    if not isinstance(d, dict):
        raise ValueError("a model must be a JSON object")
    if d.get("version") != MODEL_VERSION:
        raise ValueError(
            f"unsupported model version {d.get('version')!r}; expected {MODEL_VERSION}"
        )
    kind = d.get("kind")
    if kind == "linear":
        return LinearModel.from_dict(d)
    if kind == "quadratic":
        return QuadraticModel.from_dict(d)
    raise ValueError(f"unknown model kind {kind!r}; expected one of {MODEL_KINDS}")


def check(model: KinematicModel, stroke: StrokeRange, pose: Pose) -> Reachability:
    """Dry-run a pose through the model's exact inverse; name every actuator out of stroke.

    A pose the inverse cannot reach at all (far outside the model's box) is refused with
    the linear inverse's extensions, which lie far outside the stroke too.
    """
    p = np.asarray(pose, dtype=np.float64)
    try:
        l_um = model.inverse(p)
    except ValueError:
        lin = model.jacobian_at(np.zeros(3))
        l_um = np.asarray(np.linalg.solve(lin, p), dtype=np.float64)
    return check_extensions(stroke, Pose(*(float(v) for v in p)), l_um)


def feed_forward(model: KinematicModel, pose: ArrayLike, stroke: StrokeRange) -> FloatArray:
    """Open-loop actuator targets (µm) for poses: the model's inverse clipped to the stroke,
    what the controller's open loop sends (section 6, Figure 6 without the outer PI)."""
    return np.clip(model.inverse(pose), stroke.min_um, stroke.max_um)
