"""The paper's calibration done properly: sweep each PZT, fit J, compare open-loop accuracy.

The simulated stage is swept (Figure 5's protocol, every PZT), the constant Jacobian is
identified by least squares with standard errors (``sim.calibration``), and the
controller's end-effector open-loop accuracy is measured on the same random points
(Tables II/III's protocol) with eq. 3, eq. 5 and the identified Jacobian.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sim import paper
from sim.calibration import JacobianFit, calibrate, sweep_points
from sim.controller import ControllerConfig
from sim.experiments.random_points import DEFAULT_SETTLE_S, draw_points, run_loop
from sim.experiments.sweep import CurveSpec
from sim.linear import LinearKinematics
from sim.plant import PlantParams, SimulatedStage
from sim.types import POSE_FIELDS, FloatArray, Pose

COMPARED = ("theoretical", "paper_experimental", "identified")


@dataclass(frozen=True)
class CalibrationResult:
    fit: JacobianFit
    open_loop_mean_abs_error: dict[str, Pose]

    def to_dict(self) -> dict[str, Any]:
        return {
            "jacobian": self.fit.jacobian.tolist(),
            "stderr": self.fit.stderr.tolist(),
            "paper_jacobian": paper.JACOBIAN_EXPERIMENTAL.tolist(),
            "open_loop_mean_abs_error": {
                name: dict(zip(POSE_FIELDS, (float(v) for v in err), strict=True))
                for name, err in self.open_loop_mean_abs_error.items()
            },
        }


def calibration_experiment(
    seed: int = 1,
    n_points: int = 11,
    step_um: float = 1.0,
    readings: int = 20,
    params: PlantParams | None = None,
    settle_s: float = DEFAULT_SETTLE_S,
) -> CalibrationResult:
    """Identify J on a stage seeded ``seed``; open-loop errors at n_points random points."""
    fit = calibrate(SimulatedStage(params, seed=seed), step_um=step_um, readings=readings)
    jacobians: dict[str, FloatArray] = {
        "theoretical": paper.JACOBIAN_THEORETICAL,
        "paper_experimental": paper.JACOBIAN_EXPERIMENTAL,
        "identified": fit.jacobian,
    }
    points = draw_points(n_points, seed, LinearKinematics(paper.JACOBIAN_EXPERIMENTAL))
    errors = {}
    for name, jac in jacobians.items():
        summary = run_loop(
            points, "open", seed, params, ControllerConfig(jacobian=np.array(jac)), settle_s
        )
        errors[name] = summary.mean_abs_error
    return CalibrationResult(fit, errors)


def simulated_curves(
    seed: int = 1, readings: int = 20, params: PlantParams | None = None
) -> list[CurveSpec]:
    """Figure 5's two measured curves, from the simulated stage: what the eddy-current
    probes read as one PZT extends (the paper's "experiments"), and the linear model with
    the Jacobian identified from the calibration sweeps ("after calibration")."""
    fit = calibrate(SimulatedStage(params, seed=seed), readings=readings)
    identified = LinearKinematics(fit.jacobian)

    def measured(l_um: FloatArray) -> FloatArray:
        stage = SimulatedStage(params, seed=seed)
        sw = sweep_points(stage, np.asarray(l_um, dtype=np.float64), readings=readings)
        return sw.pose

    return [
        CurveSpec("simulated_measured", "simulated stage, eddy-current probes", measured),
        CurveSpec("calibrated", "linear model after calibration", identified.forward),
    ]
