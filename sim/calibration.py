"""Calibration as pure functions: where to measure, what to fit, how well it predicts.

Nothing here knows how data is collected: a design is the list of actuator targets to
visit, the fit takes the recorded pairs (gauge extensions l, probe pose) from any stage
(simulator, GCS emulator, hardware, a file), and the validation compares models on
held-out pairs. The models are ``sim.models``'.

- Designs: the paper's single-PZT sweeps (Figure 5, each PZT up and down its stroke with
  the others at rest, repeated), or a space-filling random design (a scrambled Latin
  hypercube, the best of several by the maximin distance) in the actuator box.
- Fit: ordinary least squares of pose = A l (eq. 5, through rest) or pose = A l + C (l ⊗ l)
  row by row; standard errors from the residuals, so they include lack of fit.
- Validation: with the servo holding the gauge at l, the open-loop pose error of a model is
  f(l) − f̂(l), so the mean |f̂(l) − pose| over held-out pairs *is* its open-loop error.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim import paper
from sim.models import (
    MODEL_KINDS,
    QUADRATIC_TERMS,
    TERM_NAMES,
    KinematicModel,
    LinearModel,
    ModelKind,
    QuadraticModel,
)
from sim.types import POSE_FIELDS, FloatArray, Pose
from sim.workspace import StrokeRange

IndexArray = NDArray[np.intp]
EQ5 = LinearModel(paper.JACOBIAN_EXPERIMENTAL)
DesignName = Literal["sweeps", "random"]
DESIGNS: tuple[DesignName, ...] = ("sweeps", "random")
# A parameter is identified when its regressor, in units of the box (l/S, l_i l_j/S²),
# spans at least this fraction of the best-spanned direction (singular value ratio).
_MIN_RCOND = 1e-3
_MAX_POINTS = 100_000


def sweep_design(stroke: StrokeRange, step_um: float = 1.0, repeats: int = 2) -> FloatArray:
    """Figure 5's protocol: each PZT up its stroke and back down in step_um steps, the
    others at the stroke minimum (rest); the whole cycle ``repeats`` times. Shape (n, 3)."""
    span = stroke.max_um - stroke.min_um
    if not 0 < step_um <= span:
        raise ValueError(f"require 0 < step_um <= {span:g}")
    if not 1 <= repeats <= 100:
        raise ValueError("require 1 <= repeats <= 100")
    up = np.arange(stroke.min_um, stroke.max_um + 1e-9, step_um)
    if stroke.max_um - up[-1] > 1e-9:
        up = np.append(up, stroke.max_um)  # always reach the top of the stroke
    cycle = np.concatenate([up, up[-2::-1]])
    parts = []
    for _ in range(repeats):
        for pzt in range(3):
            t = np.full((len(cycle), 3), stroke.min_um)
            t[:, pzt] = cycle
            parts.append(t)
    return np.vstack(parts)


def random_design(stroke: StrokeRange, n: int, seed: int, candidates: int = 20) -> FloatArray:
    """n points filling the actuator box: a scrambled Latin hypercube (one point in each
    of n slices per axis), the best of ``candidates`` by the smallest pairwise distance
    (maximin), so no two targets crowd together and every PZT sees its whole stroke."""
    if not 10 <= n <= _MAX_POINTS:
        raise ValueError(f"require 10 <= n <= {_MAX_POINTS} random design points")
    if candidates < 1:
        raise ValueError("require candidates >= 1")
    rng = np.random.default_rng(seed)
    best, best_d = np.empty((0, 3)), -1.0
    for _ in range(candidates):
        u = _latin_hypercube(rng, n)
        d = _min_distance(u)
        if d > best_d:
            best, best_d = u, d
    return np.asarray(stroke.min_um + best * (stroke.max_um - stroke.min_um), dtype=np.float64)


def _latin_hypercube(rng: np.random.Generator, n: int) -> FloatArray:
    """n points in the unit cube, exactly one in each of n equal slices of every axis,
    placed uniformly within its slice (McKay et al. 1979, scrambled)."""
    cells = np.column_stack([rng.permutation(n) for _ in range(3)])
    return np.asarray((cells + rng.uniform(size=(n, 3))) / n, dtype=np.float64)


def _min_distance(u: FloatArray) -> float:
    d2 = ((u[:, None, :] - u[None, :, :]) ** 2).sum(axis=-1)
    d2[np.diag_indices_from(d2)] = np.inf
    return float(np.sqrt(d2.min()))


def holdout_points(stroke: StrokeRange, n: int, seed: int, margin_um: float = 0.5) -> FloatArray:
    """Validation targets as Table II's: uniform in the actuator box shrunk by margin_um."""
    if not 1 <= n <= _MAX_POINTS:
        raise ValueError(f"require 1 <= n <= {_MAX_POINTS} held-out points")
    if not 0 <= 2 * margin_um < stroke.max_um - stroke.min_um:
        raise ValueError("margin_um must leave part of the stroke")
    rng = np.random.default_rng(seed)
    return rng.uniform(stroke.min_um + margin_um, stroke.max_um - margin_um, size=(n, 3))


def _pairs(l_um: ArrayLike, pose: ArrayLike) -> tuple[FloatArray, FloatArray]:
    ext = np.asarray(l_um, dtype=np.float64)
    p = np.asarray(pose, dtype=np.float64)
    if ext.ndim != 2 or ext.shape[1] != 3 or p.shape != ext.shape:
        raise ValueError(f"l_um and pose must both be (n, 3), got {ext.shape} and {p.shape}")
    if not (np.all(np.isfinite(ext)) and np.all(np.isfinite(p))):
        raise ValueError("l_um and pose must be finite")
    return ext, p


def regressors(l_um: FloatArray, kind: ModelKind) -> FloatArray:
    """Design matrix: l (eq. 5) or l followed by the products ``TERM_NAMES``, (n, 3|9)."""
    if kind == "linear":
        return l_um
    if kind == "quadratic":
        prods = [l_um[:, i] * l_um[:, j] for i, j in QUADRATIC_TERMS]
        return np.column_stack([l_um, *prods])
    raise ValueError(f"unknown model {kind!r}; expected one of {MODEL_KINDS}")


def _identifiability(x: FloatArray, span_um: float, kind: ModelKind) -> None:
    """Refuse a design that cannot see every parameter (e.g. single-PZT sweeps never move
    two PZTs at once, so l_i l_j stays at the gauge noise and C's cross terms are noise)."""
    scale = np.full(x.shape[1], span_um)
    scale[3:] = span_um**2
    s = np.linalg.svd(x / scale / np.sqrt(len(x)), compute_uv=False)
    if s[-1] < _MIN_RCOND * s[0]:
        hint = (
            " (single-PZT sweeps never move two PZTs together: use the random design)"
            if kind == "quadratic"
            else ""
        )
        raise ValueError(f"the data do not identify every {kind} model parameter{hint}")


@dataclass(frozen=True)
class Fit:
    """A fitted model with its parameters' standard errors and the residuals.

    ``stderr`` has one (3, p) row block per DOF in the order of ``regressors`` (A's
    columns, then C's); ``residual_rms`` is per DOF (µm, µm, µrad).
    """

    model: LinearModel | QuadraticModel
    coefficients: FloatArray  # (3, p), rows x, y, γ
    stderr: FloatArray  # (3, p)
    residual_rms: Pose
    n_points: int

    def to_dict(self) -> dict[str, Any]:
        names = ["l1", "l2", "l3"] + (list(TERM_NAMES) if self.model.kind == "quadratic" else [])
        return {
            "model": self.model.to_dict(),
            "terms": names,
            "coefficients": self.coefficients.tolist(),
            "stderr": self.stderr.tolist(),
            "residual_rms": pose_dict(self.residual_rms),
            "n_points": self.n_points,
        }


def fit(
    l_um: ArrayLike,
    pose: ArrayLike,
    model: ModelKind = "linear",
    box: StrokeRange | None = None,
) -> Fit:
    """Least squares of pose on the model's regressors through rest, per DOF.

    Parameters
    ----------
    l_um, pose : (n, 3) arrays
        Gauge extensions from rest (µm) and probe poses (x µm, y µm, γ µrad).
    model : "linear" or "quadratic"
        Eq. 5's constant J, or J plus the six products l_i l_j.
    box : StrokeRange, optional
        Actuator box a quadratic model must invert over; default the data's range.

    Raises ValueError for bad shapes, too few points, or a design that does not
    identify every parameter.
    """
    ext, p = _pairs(l_um, pose)
    x = regressors(ext, model)
    n, k = x.shape
    if n <= k:
        raise ValueError(f"the {model} model needs more than {k} points, got {n}")
    lo, hi = float(ext.min()), float(ext.max())
    _identifiability(x, max(hi - lo, abs(hi), abs(lo)), model)
    coef, *_ = np.linalg.lstsq(x, p, rcond=None)
    resid = p - x @ coef
    sigma2 = (resid**2).sum(axis=0) / (n - k)
    se = np.sqrt(np.outer(sigma2, np.diag(np.linalg.inv(x.T @ x))))
    c = np.ascontiguousarray(coef.T)
    fitted: LinearModel | QuadraticModel
    if model == "linear":
        fitted = LinearModel(c)
    else:
        fitted = QuadraticModel(c[:, :3], c[:, 3:], box if box is not None else StrokeRange(lo, hi))
    rms = np.sqrt((resid**2).mean(axis=0))
    return Fit(fitted, c, se, Pose(*(float(v) for v in rms)), n)


def open_loop_error(model: KinematicModel, l_um: ArrayLike, pose: ArrayLike) -> Pose:
    """Mean |model(l) − pose| per DOF over held-out pairs: the model's open-loop error.

    With the servo holding the gauge at l = f̂⁻¹(desired), the stage goes to f(l) and
    misses by f(l) − f̂(l); so the prediction error at measured pairs is the open-loop
    positioning error at those points (section 6, Table III's quantity).
    """
    ext, p = _pairs(l_um, pose)
    if len(ext) == 0:
        raise ValueError("no held-out points")
    err = np.abs(model.forward(ext) - p).mean(axis=0)
    return Pose(*(float(v) for v in err))


def validation(
    models: Mapping[str, KinematicModel], l_um: ArrayLike, pose: ArrayLike
) -> dict[str, dict[str, float]]:
    """``open_loop_error`` of each named model on the same held-out pairs, JSON-ready."""
    return {name: pose_dict(open_loop_error(m, l_um, pose)) for name, m in models.items()}


@dataclass(frozen=True)
class Calibration:
    """A fit and its held-out validation beside eq. 5's, JSON-ready via ``to_dict``."""

    fit: Fit
    validation: dict[str, dict[str, float]]  # "eq5", "identified": mean |error| per DOF
    n_holdout: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "fit": self.fit.to_dict(),
            "validation": self.validation,
            "n_holdout": self.n_holdout,
        }


def calibrate(
    l_um: ArrayLike,
    pose: ArrayLike,
    holdout_l_um: ArrayLike,
    holdout_pose: ArrayLike,
    model: ModelKind = "linear",
    box: StrokeRange | None = None,
) -> Calibration:
    """Fit ``model`` to (l_um, pose) and compare its open-loop error with eq. 5's on the
    held-out pairs, which must not have been fitted (an honest validation)."""
    f = fit(l_um, pose, model, box)
    models: dict[str, KinematicModel] = {"eq5": EQ5, "identified": f.model}
    held_l, _ = _pairs(holdout_l_um, holdout_pose)
    return Calibration(f, validation(models, holdout_l_um, holdout_pose), len(held_l))


def split(n: int, holdout_fraction: float, seed: int) -> tuple[IndexArray, IndexArray]:
    """Random partition of n rows into (fit, held-out) index arrays, each sorted."""
    if not 0 < holdout_fraction < 1:
        raise ValueError("require 0 < holdout_fraction < 1")
    n_out = round(n * holdout_fraction)
    if n_out < 1 or n - n_out < 1:
        raise ValueError(f"{n} rows cannot be split {holdout_fraction:g} held out")
    perm = np.random.default_rng(seed).permutation(n)
    return np.sort(perm[n_out:]), np.sort(perm[:n_out])


def pose_dict(p: Pose | FloatArray) -> dict[str, float]:
    """(x, y, γ) as {"x_um", "y_um", "gamma_urad"} floats."""
    return dict(zip(POSE_FIELDS, (float(v) for v in p), strict=True))
