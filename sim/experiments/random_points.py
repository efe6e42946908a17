"""Tables II/III: the end-effector sent to N random reachable points, open and closed loop.

Protocol (section 6): for each point the controller is given the desired pose; after a
settling time the pose is read once from the eddy-current probes (as the paper's single
readings) and, because this is a simulator, also taken from the truth. The means of the
absolute errors per DOF are Table III's numbers.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim import paper
from sim.controller import ControllerConfig, LoopMode
from sim.engine import (
    POINT_SETTLE_S,
    PointSettings,
    PoseMap,
    StageSession,
    table3_mean,
    visit_points,
)
from sim.engine_kernel import KernelSession
from sim.linear import LinearKinematics
from sim.plant import DEFAULT_STROKE, PlantParams
from sim.types import POSE_FIELDS, FloatArray, Pose
from sim.workspace import StrokeRange

DEFAULT_SETTLE_S = POINT_SETTLE_S


def draw_points(
    n: int,
    seed: int,
    kin: PoseMap | None = None,
    stroke: StrokeRange = DEFAULT_STROKE,
    margin_um: float = 0.5,
) -> list[Pose]:
    """N poses reachable with ``kin`` (eq. 5 by default), with a margin to every limit.

    Drawn uniformly in the actuator box shrunk by margin_um and mapped through the
    Jacobian, so each point leaves the closed loop room to correct the model's error.
    """
    if n < 1:
        raise ValueError("require n >= 1")
    if not 0 <= 2 * margin_um < stroke.max_um - stroke.min_um:
        raise ValueError("margin_um must leave part of the stroke")
    k: PoseMap = kin if kin is not None else LinearKinematics(paper.JACOBIAN_EXPERIMENTAL)
    rng = np.random.default_rng(seed)
    ext = rng.uniform(stroke.min_um + margin_um, stroke.max_um - margin_um, size=(n, 3))
    return [Pose(*(float(v) for v in p)) for p in k.forward(ext)]


@dataclass(frozen=True)
class PointResult:
    """One point: desired, measured (one probe reading) and true pose."""

    desired: Pose
    measured: Pose
    true: Pose | None  # None on hardware: only a simulator knows the truth

    @property
    def abs_error(self) -> Pose:
        return _abs_diff(self.measured, self.desired)

    @property
    def true_abs_error(self) -> Pose | None:
        return None if self.true is None else _abs_diff(self.true, self.desired)


def _abs_diff(a: Pose, b: Pose) -> Pose:
    """|a − b| per DOF in plain floats (numpy's values, at a tenth of its cost)."""
    return Pose(abs(a[0] - b[0]), abs(a[1] - b[1]), abs(a[2] - b[2]))


@dataclass(frozen=True)
class LoopSummary:
    """Table III for one loop mode: per-DOF mean absolute errors, measured and true."""

    points: tuple[PointResult, ...]
    mean_abs_error: Pose
    mean_true_abs_error: Pose | None


def summarize(points: Sequence[PointResult]) -> LoopSummary:
    """Per-DOF means of |measured − desired| and |true − desired| (µm, µm, µrad)."""
    if not points:
        raise ValueError("no points to summarize")
    errors = [e for e in (p.true_abs_error for p in points) if e is not None]
    truth = table3_mean(errors) if len(errors) == len(points) else None
    return LoopSummary(tuple(points), table3_mean([p.abs_error for p in points]), truth)


def run_loop(
    points: Sequence[Pose],
    mode: LoopMode,
    seed: int,
    params: PlantParams | None = None,
    config: ControllerConfig | None = None,
    settle_s: float = DEFAULT_SETTLE_S,
    session: StageSession | None = None,
) -> LoopSummary:
    """Visit the points in order in one loop mode: the engine's protocol
    (``sim.engine.visit_points``) on ``session``, by default a fresh simulated stage
    from rest on the compiled stepper."""
    if session is None:
        session = KernelSession(seed, params, config)
    records = visit_points(session, points, mode, PointSettings(settle_s=settle_s))
    return summarize([_point(r) for r in records])


def _point(record: dict[str, Any]) -> PointResult:
    def pose(key: str) -> Pose | None:
        d = record[key]
        return None if d is None else Pose(d["x_um"], d["y_um"], d["gamma_urad"])

    desired, measured = pose("desired"), pose("measured")
    if desired is None or measured is None:
        raise ValueError("the stage gives no probe readings: Table III needs them")
    return PointResult(desired, measured, pose("true"))


@dataclass(frozen=True)
class RandomPointsResult:
    seed: int
    n: int
    simulated_s: float
    loops: dict[str, LoopSummary]

    def to_dict(self) -> dict[str, Any]:
        return {
            "seed": self.seed,
            "n": self.n,
            "simulated_s": self.simulated_s,
            "loops": {mode: _summary_dict(s) for mode, s in self.loops.items()},
        }


def _pose_dict(p: Pose | None) -> dict[str, float] | None:
    if p is None:
        return None
    return {"x_um": float(p[0]), "y_um": float(p[1]), "gamma_urad": float(p[2])}


def _summary_dict(s: LoopSummary) -> dict[str, Any]:
    return {
        "points": [
            {
                "desired": _pose_dict(p.desired),
                "measured": _pose_dict(p.measured),
                "true": _pose_dict(p.true),
                "abs_error": _pose_dict(p.abs_error),
            }
            for p in s.points
        ],
        "mean_abs_error": _pose_dict(s.mean_abs_error),
        "mean_true_abs_error": _pose_dict(s.mean_true_abs_error),
    }


def random_points(
    n: int = 11,
    seed: int = 1,
    loops: Sequence[LoopMode] = ("open", "closed"),
    params: PlantParams | None = None,
    config: ControllerConfig | None = None,
    settle_s: float = DEFAULT_SETTLE_S,
    sessions: Callable[[], StageSession] | None = None,
) -> RandomPointsResult:
    """Tables II/III's protocol: the same N points in every requested loop mode (on
    ``sessions()``, e.g. a GCS stage, instead of a fresh simulated stage per mode)."""
    cfg = config if config is not None else ControllerConfig()
    points = draw_points(n, seed, LinearKinematics(cfg.jacobian), cfg.stroke)
    results: dict[str, LoopSummary] = {
        m: run_loop(points, m, seed, params, cfg, settle_s, sessions() if sessions else None)
        for m in loops
    }
    return RandomPointsResult(seed, n, n * settle_s * len(loops), results)


def merge(results: Sequence[RandomPointsResult]) -> RandomPointsResult:
    """One result from runs of the same points in different loop modes (e.g. one mode
    each, computed apart): the loops in the order given, their simulated times summed."""
    if not results:
        raise ValueError("nothing to merge")
    first = results[0]
    if any((r.seed, r.n) != (first.seed, first.n) for r in results):
        raise ValueError("results of different points cannot be merged")
    loops: dict[str, LoopSummary] = {}
    for r in results:
        if loops.keys() & r.loops.keys():
            raise ValueError(f"loop modes {sorted(loops.keys() & r.loops.keys())} given twice")
        loops.update(r.loops)
    return RandomPointsResult(first.seed, first.n, sum(r.simulated_s for r in results), loops)


def table3_ratio(result: RandomPointsResult) -> dict[str, FloatArray]:
    """Our measured mean errors over the paper's Table III, per loop mode (x, y, γ)."""
    out = {}
    for mode, s in result.loops.items():
        ref = paper.TABLE3_MEAN_ABS_ERROR[mode]
        out[mode] = np.array(s.mean_abs_error) / np.array([ref[f] for f in POSE_FIELDS])
    return out
