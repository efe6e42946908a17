"""What each kind of run does on the live stage: ``sim.engine``'s protocols, nothing else.

``RunParams`` carries every kind's parameters flat (JSON across the process link; the API
validates them per kind). ``execute`` runs one on a ``LoopSession`` and returns the
JSON-ready result the store keeps beside the run's points and its HDF5 trace.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from sim.controller import LoopMode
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

RunKind = Literal["random_points", "sweep", "step", "calibrate"]
RUN_KINDS: tuple[RunKind, ...] = ("random_points", "sweep", "step", "calibrate")
RunLoop = Literal["open", "closed", "both"]


@dataclass(frozen=True)
class RunParams:
    """What ``POST /api/runs`` asks for; each kind reads its own fields."""

    n: int = 11
    seed: int = 1
    loop: RunLoop = "both"
    settle_timeout_s: float = 5.0
    kind: str = "random_points"
    # sweep (Figure 5): one PZT over [0, stroke_um] in step_um steps
    pzt: int = 1
    stroke_um: float = 10.0
    step_um: float = 1.0
    settle_s: float = 0.05
    readings: int = 20
    # step: to desired (x µm, y µm, γ µrad), recorded for duration_s
    desired: Sequence[float] | None = None
    duration_s: float = 0.3
    # calibrate (sim.calibration's designs and models)
    design: str = "sweeps"
    model: str = "linear"
    n_design: int = 60
    repeats: int = 2
    n_holdout: int = 40

    @property
    def modes(self) -> tuple[LoopMode, ...]:
        return ("open", "closed") if self.loop == "both" else (self.loop,)

    def to_dict(self) -> dict[str, Any]:
        """The fields this kind reads (stored with the run)."""
        fields = _FIELDS.get(self.kind, ())
        out = {k: getattr(self, k) for k in ("kind", *fields)}
        if out.get("desired") is not None:
            out["desired"] = list(out["desired"])
        return out


_FIELDS: dict[str, tuple[str, ...]] = {
    "random_points": ("n", "seed", "loop", "settle_timeout_s"),
    "sweep": ("pzt", "stroke_um", "step_um", "settle_s", "readings"),
    "step": ("desired", "loop", "duration_s", "seed"),
    "calibrate": ("design", "model", "seed", "n_design", "step_um", "repeats", "readings",
                  "n_holdout", "settle_s"),
}  # fmt: skip


def _random_points(s: StageSession, p: RunParams, on_point: OnPoint) -> dict[str, Any]:
    points = draw_points(p.n, p.seed, s.kinematics, s.stroke)
    how = PointSettings(settle_s=0.0, wait_on_target=True, timeout_s=p.settle_timeout_s)
    out: dict[str, Any] = {"measured": {}, "true": {}}
    for mode in p.modes:
        records = visit_points(s, points, mode, how, on_point)
        for kind, key in (("measured", "abs_error"), ("true", "true_abs_error")):
            mean = mean_abs_error(records, key)
            if mean is not None:
                out[kind][mode] = mean
    return {"mean_abs_error": out["measured"], "mean_true_abs_error": out["true"]}


def _sweep(s: StageSession, p: RunParams, on_point: OnPoint) -> dict[str, Any]:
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


def _step(s: StageSession, p: RunParams, on_point: OnPoint) -> dict[str, Any]:
    if p.desired is None:
        raise ValueError("a step run needs desired (x_um, y_um, gamma_urad)")
    desired = Pose(*p.desired)
    loops = {}
    for i, mode in enumerate(p.modes):  # each mode steps from rest, settled first
        m = step_on(s, desired, mode, p.duration_s, Pose(0.0, 0.0, 0.0)).metrics
        loops[mode] = metrics_dict(m)
        on_point(mode, i, len(p.modes), loops[mode])
    return {"desired": pose_dict(desired), "duration_s": p.duration_s, "loops": loops}


def _calibrate(s: StageSession, p: RunParams, on_point: OnPoint) -> dict[str, Any]:
    settings = CalibrationSettings(
        design=p.design,  # type: ignore[arg-type]  # validated by the API
        model=p.model,  # type: ignore[arg-type]
        seed=p.seed, n_random=p.n_design, step_um=p.step_um, repeats=p.repeats,
        readings=p.readings, n_holdout=p.n_holdout, settle_s=p.settle_s,
    )  # fmt: skip
    return run_calibration(s, settings, on_point).to_dict()


_EXECUTORS = {
    "random_points": _random_points,
    "sweep": _sweep,
    "step": _step,
    "calibrate": _calibrate,
}


def execute(session: StageSession, p: RunParams, on_point: OnPoint) -> dict[str, Any]:
    """Run ``p.kind``'s protocol; its result, JSON-ready."""
    run = _EXECUTORS.get(p.kind)
    if run is None:
        raise ValueError(f"unknown run kind {p.kind!r}; expected one of {RUN_KINDS}")
    return run(session, p, on_point)
