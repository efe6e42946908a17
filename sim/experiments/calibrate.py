"""Calibration on the simulated stage: visit a design, fit a model, validate it held out.

The runner is a thin loop over the design (``measure``: hold each target, average the
gauge and probe readings); everything else is ``sim.calibration``, which does not care
where the pairs came from. On top of the held-out validation it runs Table III's
open-loop protocol (random points, 0.3 s each, one probe reading) with eq. 5 and with the
identified model as feed-forward, so the paper's table can be set beside both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sim import paper
from sim.calibration import (
    EQ5,
    Calibration,
    DesignName,
    calibrate,
    fit,
    holdout_points,
    pose_dict,
    random_design,
    sweep_design,
)
from sim.experiments.random_points import (
    DEFAULT_SETTLE_S,
    LoopSummary,
    PointResult,
    draw_points,
    summarize,
)
from sim.experiments.sweep import CurveSpec
from sim.models import KinematicModel, ModelKind, feed_forward
from sim.plant import PlantParams, SimulatedStage
from sim.types import FloatArray, Pose
from sim.workspace import StrokeRange

CALIBRATION_SETTLE_S = 0.05  # the servo settles a 10 µm jump in ~20 ms
READING_PERIOD_S = 0.001  # the DS1104 sampling the probes


def measure(
    stage: SimulatedStage,
    targets_um: FloatArray,
    settle_s: float = CALIBRATION_SETTLE_S,
    readings: int = 20,
) -> tuple[FloatArray, FloatArray]:
    """Hold each row of targets_um (n, 3) for settle_s, then average ``readings`` readings
    1 ms apart: (gauge extensions (n, 3) µm, probe poses (n, 3))."""
    if readings < 1:
        raise ValueError("require readings >= 1")
    l_rows, pose_rows = [], []
    for targets in np.asarray(targets_um, dtype=np.float64):
        stage.advance(targets, settle_s)
        rs = [stage.advance(targets, READING_PERIOD_S) for _ in range(readings)]
        l_rows.append(np.mean([r.strain_um for r in rs], axis=0))
        pose_rows.append(np.mean([r.sensor_pose for r in rs], axis=0))
    return np.array(l_rows), np.array(pose_rows)


def design_targets(
    design: DesignName,
    stroke: StrokeRange,
    seed: int,
    n_random: int = 60,
    step_um: float = 1.0,
    repeats: int = 2,
) -> FloatArray:
    """The targets of ``design``: "sweeps" (Figure 5, up and down) or "random" (LHS)."""
    if design == "sweeps":
        return sweep_design(stroke, step_um, repeats)
    if design == "random":
        return random_design(stroke, n_random, seed)
    raise ValueError(f"unknown design {design!r}; expected 'sweeps' or 'random'")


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


def _seeds(seed: int) -> tuple[int, int]:
    """Independent seeds for the design and the held-out points, both from ``seed``."""
    a, b = np.random.SeedSequence(seed).spawn(2)
    return int(a.generate_state(1)[0]), int(b.generate_state(1)[0])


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
                    "mean_true_abs_error": pose_dict(s.mean_true_abs_error),
                    "n_points": len(s.points),
                }
                for name, s in self.open_loop.items()
            },
            "paper_open_loop": paper.TABLE3_MEAN_ABS_ERROR["open"],
            "paper_jacobian": paper.JACOBIAN_EXPERIMENTAL.tolist(),
        }


@dataclass(frozen=True)
class RunSettings:
    """How the simulated calibration is run; every default is the CLI's."""

    design: DesignName = "sweeps"
    model: ModelKind = "linear"
    seed: int = 1
    n_random: int = 60
    step_um: float = 1.0
    repeats: int = 2
    readings: int = 20
    n_holdout: int = 40
    n_table3: int = 11
    settle_s: float = CALIBRATION_SETTLE_S


def calibration_experiment(
    settings: RunSettings | None = None, params: PlantParams | None = None
) -> CalibrationRun:
    """Visit the design and then held-out points on one stage, fit, validate, and run
    Table III's open loop with eq. 5 and with the identified model."""
    s = settings if settings is not None else RunSettings()
    stage = SimulatedStage(params, seed=s.seed)
    design_seed, holdout_seed = _seeds(s.seed)
    targets = design_targets(s.design, stage.stroke, design_seed, s.n_random, s.step_um, s.repeats)
    held = holdout_points(stage.stroke, s.n_holdout, holdout_seed)
    l_fit, pose_fit = measure(stage, targets, s.settle_s, s.readings)
    l_out, pose_out = measure(stage, held, s.settle_s, s.readings)
    cal = calibrate(l_fit, pose_fit, l_out, pose_out, s.model, stage.stroke)
    points = draw_points(s.n_table3, s.seed, EQ5, stage.stroke)
    open_loop = {
        name: open_loop_points(m, points, s.seed, params)
        for name, m in (("eq5", EQ5), ("identified", cal.fit.model))
    }
    return CalibrationRun(s.design, s.seed, cal, open_loop)


def simulated_curves(
    seed: int = 1, readings: int = 20, params: PlantParams | None = None
) -> list[CurveSpec]:
    """Figure 5's two measured curves, from the simulated stage: what the eddy-current
    probes read as one PZT extends (the paper's "experiments"), and the linear model with
    the Jacobian identified from the calibration sweeps ("after calibration")."""
    stage = SimulatedStage(params, seed=seed)
    l_um, pose = measure(stage, sweep_design(stage.stroke, 1.0, 1), readings=readings)
    identified = fit(l_um, pose, "linear").model

    def measured(l_um: FloatArray) -> FloatArray:
        return measure(SimulatedStage(params, seed=seed), l_um, readings=readings)[1]

    return [
        CurveSpec("simulated_measured", "simulated stage, eddy-current probes", measured),
        CurveSpec("calibrated", "linear model after calibration", identified.forward),
    ]
