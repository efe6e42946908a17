"""Identify the constant Jacobian from sweeps: the paper's calibration, done by least squares.

Each PZT in turn is stepped over its stroke with the others at rest (Figure 5's
protocol), the servo holding the strain gauge on target. At every step the gauge
extensions and the eddy-current pose are averaged over a number of readings. The model
pose = J l (increments from rest, as eq. 5) is fitted to all steps of all sweeps at
once, row by row, with ordinary least squares; the standard errors come from the
residuals, which hold both the probe noise and the mechanism's non-linearity (lack of
fit), so they are honest about either.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim.plant.stage import SimulatedStage
from sim.types import FloatArray


@dataclass(frozen=True)
class Sweep:
    """Averaged sweep data: gauge extensions (N, 3) µm and poses (N, 3) (µm, µm, µrad)."""

    l_um: FloatArray
    pose: FloatArray


@dataclass(frozen=True)
class JacobianFit:
    """Least-squares Jacobian with its standard errors; rows x, y (µm/µm) and γ (µrad/µm)."""

    jacobian: FloatArray
    stderr: FloatArray
    residual_rms: FloatArray  # per DOF
    n_points: int


def sweep_points(
    stage: SimulatedStage, targets_um: FloatArray, settle_s: float = 0.05, readings: int = 20
) -> Sweep:
    """Hold each row of targets_um (N, 3) for settle_s, then average ``readings`` readings
    taken 1 ms apart (the DS1104 sampling the probes): gauge extensions and probe pose."""
    if readings < 1:
        raise ValueError("require readings >= 1")
    l_rows, pose_rows = [], []
    for targets in np.asarray(targets_um, dtype=np.float64):
        stage.advance(targets, settle_s)
        rs = [stage.advance(targets, 0.001) for _ in range(readings)]
        l_rows.append(np.mean([r.strain_um for r in rs], axis=0))
        pose_rows.append(np.mean([r.sensor_pose for r in rs], axis=0))
    return Sweep(np.array(l_rows), np.array(pose_rows))


def sweep_stage(
    stage: SimulatedStage,
    levels_um: Sequence[float],
    settle_s: float = 0.05,
    readings: int = 20,
) -> Sweep:
    """Step each PZT over levels_um with the others at the stroke minimum (Figure 5),
    back to rest between PZTs, and average the readings at every step."""
    rest = stage.stroke.min_um
    parts = []
    for pzt in range(3):
        targets = np.full((len(levels_um), 3), rest)
        targets[:, pzt] = levels_um
        parts.append(sweep_points(stage, targets, settle_s, readings))
        stage.advance([rest, rest, rest], settle_s)
    return Sweep(np.vstack([p.l_um for p in parts]), np.vstack([p.pose for p in parts]))


def fit_jacobian(sweep: Sweep) -> JacobianFit:
    """Ordinary least squares of pose = J l (through rest) with every element's standard error."""
    x = sweep.l_um
    n, p = x.shape
    if n <= p:
        raise ValueError(f"need more than {p} sweep points, got {n}")
    coef, *_ = np.linalg.lstsq(x, sweep.pose, rcond=None)
    resid = sweep.pose - x @ coef
    sigma2 = (resid**2).sum(axis=0) / (n - p)
    cov_unit = np.linalg.inv(x.T @ x)
    se = np.sqrt(np.outer(sigma2, np.diag(cov_unit)))
    return JacobianFit(
        jacobian=np.asarray(coef.T, dtype=np.float64).copy(),
        stderr=se,
        residual_rms=np.sqrt((resid**2).mean(axis=0)),
        n_points=n,
    )


def calibrate(
    stage: SimulatedStage,
    step_um: float = 1.0,
    settle_s: float = 0.05,
    readings: int = 20,
) -> JacobianFit:
    """Sweep the stage over its stroke in step_um steps and fit the Jacobian."""
    if not step_um > 0:
        raise ValueError("require step_um > 0")
    s = stage.stroke
    levels = np.arange(s.min_um, s.max_um + 1e-9, step_um)
    return fit_jacobian(sweep_stage(stage, levels.tolist(), settle_s, readings))
