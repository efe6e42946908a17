"""Calibration on the simulated stage: visit a design, fit a model, validate it held out.

The runner is a thin loop over the design (``measure``: hold each target, average the
gauge and probe readings); everything else is ``sim.calibration``, which does not care
where the pairs came from. On top of the held-out validation it runs Table III's
open-loop protocol (random points, 0.3 s each, one probe reading) with eq. 5 and with the
identified model as feed-forward, so the paper's table can be set beside both.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim import paper
from sim.calibration import EQ5, Calibration, DesignName, fit, pose_dict, sweep_design
from sim.engine import CalibrationSettings, StageSession, measure, run_calibration
from sim.engine import design_targets as design_targets  # the CLI and tests import it here
from sim.engine_kernel import KernelSession
from sim.experiments.random_points import (
    DEFAULT_SETTLE_S,
    LoopSummary,
    PointResult,
    draw_points,
    summarize,
)
from sim.experiments.sweep import CurveSpec
from sim.models import KinematicModel, feed_forward
from sim.plant import DEFAULT_STROKE, PlantParams, SimulatedStage
from sim.types import FloatArray, Pose


def open_loop_points(
    model: KinematicModel,
    points: list[Pose],
    seed: int,
    params: PlantParams | None = None,
    settle_s: float = DEFAULT_SETTLE_S,
) -> LoopSummary:
    """Table III's open loop with ``model`` as feed-forward: a fresh stage from rest is
    sent to clip(model⁻¹(desired)) for settle_s per point, then read once, as the
    controller's open loop does (``Controller`` in "open" mode with J replaced by model)."""
    stage = SimulatedStage(params, seed=seed)
    targets = feed_forward(model, np.array(points), stage.stroke)
    results = []
    for desired, t in zip(points, targets, strict=True):
        r = stage.advance(t, settle_s)
        results.append(PointResult(desired, r.sensor_pose, r.true_pose))
    return summarize(results)


@dataclass(frozen=True)
class CalibrationRun:
    """A simulated calibration: what was visited, the fit, validation and Table III."""

    design: DesignName
    seed: int
    calibration: Calibration
    open_loop: dict[str, LoopSummary]  # "eq5", "identified"

    def to_dict(self) -> dict[str, Any]:
        return {
            "source": "sim",
            "design": self.design,
            "seed": self.seed,
            **self.calibration.to_dict(),
            "open_loop": {
                name: {
                    "mean_abs_error": pose_dict(s.mean_abs_error),
                    "mean_true_abs_error": None
                    if s.mean_true_abs_error is None
                    else pose_dict(s.mean_true_abs_error),
                    "n_points": len(s.points),
                }
                for name, s in self.open_loop.items()
            },
            "paper_open_loop": paper.TABLE3_MEAN_ABS_ERROR["open"],
            "paper_jacobian": paper.JACOBIAN_EXPERIMENTAL.tolist(),
        }


RunSettings = CalibrationSettings  # the CLI's name for it


def calibration_experiment(
    settings: CalibrationSettings | None = None,
    params: PlantParams | None = None,
    n_table3: int = 11,
) -> CalibrationRun:
    """Visit the design and then held-out points on one stage, fit, validate, and run
    Table III's open loop with eq. 5 and with the identified model."""
    s = settings if settings is not None else RunSettings()
    cal = run_calibration(KernelSession(s.seed, params), s)
    points = draw_points(n_table3, s.seed, EQ5, DEFAULT_STROKE)
    open_loop = {
        name: open_loop_points(m, points, s.seed, params)
        for name, m in (("eq5", EQ5), ("identified", cal.fit.model))
    }
    return CalibrationRun(s.design, s.seed, cal, open_loop)


def simulated_curves(
    seed: int = 1,
    readings: int = 20,
    params: PlantParams | None = None,
    session: Callable[[], StageSession] | None = None,
) -> list[CurveSpec]:
    """Figure 5's two measured curves: what the eddy-current probes read as one PZT extends
    (the paper's "experiments"), and the linear model with the Jacobian identified from the
    calibration sweeps ("after calibration"). On the simulated stage unless ``session``
    gives another (a GCS controller: the same protocol, in real time)."""
    make = session if session is not None else (lambda: KernelSession(seed, params))
    l_um, pose = measure(make(), sweep_design(DEFAULT_STROKE, 1.0, 1), readings=readings)
    identified = fit(l_um, pose, "linear").model

    def measured(l_um: FloatArray) -> FloatArray:
        return measure(make(), l_um, readings=readings)[1]

    name, label = (
        ("simulated_measured", "simulated stage, eddy-current probes")
        if session is None
        else ("measured", "the stage's eddy-current probes")
    )
    return [
        CurveSpec(name, label, measured),
        CurveSpec("calibrated", "linear model after calibration", identified.forward),
    ]
