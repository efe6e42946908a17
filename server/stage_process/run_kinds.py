"""What each kind of run does on the live stage: ``sim.engine``'s protocols, nothing else.

A run is one typed model per kind (``server.common.run_specs``: the API's body, the wire's
argument, the executor's input alike). ``execute`` runs one on a ``StageSession`` and
returns the JSON-ready result the store keeps beside the run's points and its HDF5 trace.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from server.common.run_specs import (
    CalibrateRunIn,
    RandomPointsRunIn,
    RunSpecModel,
    StepRunIn,
    SweepRunIn,
    loop_modes,
)
from sim.engine import (
    CalibrationSettings,
    OnPoint,
    PointSettings,
    StageSession,
    mean_abs_error,
    measure,
    pose_dict,
    run_calibration,
    visit_points,
)
from sim.experiments.random_points import draw_points
from sim.experiments.step import metrics_dict, step_on
from sim.experiments.sweep import extension_steps_um, single_pzt_inputs_um
from sim.types import Pose


def _random_points(s: StageSession, p: RandomPointsRunIn, on_point: OnPoint) -> dict[str, Any]:
    points = draw_points(p.n, p.seed, s.kinematics, s.stroke)
    how = PointSettings(settle_s=p.settle_s, timeout_s=p.settle_timeout_s)  # as the CLI's
    out: dict[str, Any] = {"measured": {}, "true": {}}
    for mode in loop_modes(p.loop):
        records = visit_points(s, points, mode, how, on_point)
        for kind, key in (("measured", "abs_error"), ("true", "true_abs_error")):
            mean = mean_abs_error(records, key)
            if mean is not None:
                out[kind][mode] = mean
    return {"mean_abs_error": out["measured"], "mean_true_abs_error": out["true"]}


def _sweep(s: StageSession, p: SweepRunIn, on_point: OnPoint) -> dict[str, Any]:
    if not 0 < p.stroke_um <= s.stroke.max_um:
        raise ValueError(f"stroke_um must be in (0, {s.stroke.max_um:g}] on this stage")
    targets = single_pzt_inputs_um(p.pzt, extension_steps_um(p.stroke_um, p.step_um))
    l_um, pose = measure(s, targets, p.settle_s, p.readings, on_point, "sweep")
    model = np.asarray(s.kinematics.forward(targets))
    return {
        "pzt": p.pzt,
        "target_um": targets[:, p.pzt - 1].tolist(),
        "l_um": l_um.tolist(),
        "measured": [pose_dict(row) for row in pose],
        "model": [pose_dict(row) for row in model],
    }


def _step(s: StageSession, p: StepRunIn, on_point: OnPoint) -> dict[str, Any]:
    desired = p.desired.pose()
    modes = loop_modes(p.loop)
    loops = {}
    for i, mode in enumerate(modes):  # each mode steps from rest, settled first
        m = step_on(s, desired, mode, p.duration_s, Pose(0.0, 0.0, 0.0)).metrics
        loops[mode] = metrics_dict(m)
        on_point(mode, i, len(modes), loops[mode])
    return {"desired": pose_dict(desired), "duration_s": p.duration_s, "loops": loops}


def _calibrate(s: StageSession, p: CalibrateRunIn, on_point: OnPoint) -> dict[str, Any]:
    settings = CalibrationSettings(
        design=p.design,
        model=p.model,
        seed=p.seed, n_random=p.n_design, step_um=p.step_um, repeats=p.repeats,
        readings=p.readings, n_holdout=p.n_holdout, settle_s=p.settle_s,
    )  # fmt: skip
    return run_calibration(s, settings, on_point).to_dict()


def execute(session: StageSession, p: RunSpecModel, on_point: OnPoint) -> dict[str, Any]:
    """Run ``p``'s protocol; its result, JSON-ready."""
    if isinstance(p, RandomPointsRunIn):
        return _random_points(session, p, on_point)
    if isinstance(p, SweepRunIn):
        return _sweep(session, p, on_point)
    if isinstance(p, StepRunIn):
        return _step(session, p, on_point)
    return _calibrate(session, p, on_point)
