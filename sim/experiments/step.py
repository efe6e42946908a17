"""Step response of the stage: a PZT step or a pose step, end-effector open and closed loop.

The stage starts at rest (or held at ``start``); at t = 0 the controller gets the new
setpoint, and the run is recorded every servo period (10 kHz: the flexure modes show,
not aliased by the 1 kHz outer rate). Settling time is taken on the true pose against its
final value (mean of the last 10 %), with a band of 2 % of the commanded step or the
controller's on-target tolerance, whichever is larger; overshoot is the excursion past
the final value as a percentage of the commanded step, for the DOFs commanded to move
by more than their tolerance (0 for the others); the final error is against the desired
pose, which in open loop holds the Jacobian's error.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.controller import ControllerConfig, LoopMode
from sim.engine import Series, StageSession, step_series
from sim.engine_kernel import KernelSession
from sim.plant import PlantParams
from sim.types import POSE_FIELDS, FloatArray, Pose

_BAND_FRACTION = 0.02
_MIN_STEP = 1e-9


def pzt_step_pose(pzt: int, um: float, config: ControllerConfig | None = None) -> Pose:
    """The pose the controller's Jacobian assigns to PZT ``pzt`` (1…3) at ``um`` µm alone."""
    if pzt not in (1, 2, 3):
        raise ValueError("pzt must be 1, 2 or 3")
    cfg = config if config is not None else ControllerConfig()
    ext = np.zeros(3)
    ext[pzt - 1] = um
    return Pose(*(float(v) for v in cfg.jacobian @ ext))


@dataclass(frozen=True)
class StepMetrics:
    settling_s: tuple[float, float, float]  # per DOF; 0 when the DOF does not move
    overshoot_percent: tuple[float, float, float]
    final_error: Pose  # true − desired at the end
    on_target_s: float | None  # first time from which the controller's ONT stays true


def _metrics(trace: Series, start: FloatArray, desired: Pose, tol: Sequence[float]) -> StepMetrics:
    y = trace.true_pose
    tail = max(1, len(y) // 10)
    final = y[-tail:].mean(axis=0)
    settling, overshoot = [], []
    for k in range(3):
        step = desired[k] - start[k]
        band = max(_BAND_FRACTION * abs(step), tol[k])
        outside = np.nonzero(np.abs(y[:, k] - final[k]) > band)[0]
        settling.append(float(trace.t_s[outside[-1]]) if len(outside) else 0.0)
        if abs(step) <= max(tol[k], _MIN_STEP):
            overshoot.append(0.0)
            continue
        past = np.max(np.sign(step) * (y[:, k] - final[k]))
        overshoot.append(float(max(0.0, past) / abs(step) * 100.0))
    off = np.nonzero(trace.on_target < 0.5)[0]
    if len(off) == 0:
        ont: float | None = 0.0
    elif off[-1] + 1 < len(trace.t_s):
        ont = float(trace.t_s[off[-1] + 1])
    else:
        ont = None
    return StepMetrics(
        (settling[0], settling[1], settling[2]),
        (overshoot[0], overshoot[1], overshoot[2]),
        Pose(*(y[-1] - np.array(desired)).tolist()),
        ont,
    )


@dataclass(frozen=True)
class StepRun:
    mode: LoopMode
    trace: Series
    metrics: StepMetrics


def step_run(
    desired: Pose,
    mode: LoopMode,
    duration_s: float = 0.3,
    seed: int = 1,
    params: PlantParams | None = None,
    config: ControllerConfig | None = None,
    start: Pose | None = None,
) -> StepRun:
    """Record the response from rest (or from ``start``, settled for 0.3 s in the same
    mode) to ``desired`` in one loop mode: ``sim.engine.step_series`` on the simulator."""
    session = KernelSession(seed, params, config)
    return step_on(session, desired, mode, duration_s, start)


def step_on(
    session: StageSession,
    desired: Pose,
    mode: LoopMode,
    duration_s: float,
    start: Pose | None = None,
) -> StepRun:
    """The step response in one loop mode on any stage session, with its metrics."""
    trace, origin = step_series(session, desired, mode, duration_s, start)
    return StepRun(mode, trace, _metrics(trace, origin, desired, session.tolerance))


@dataclass(frozen=True)
class StepResult:
    desired: Pose
    pzt: int | None
    um: float | None
    duration_s: float
    runs: tuple[StepRun, ...]
    start: Pose | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "desired": _pose(self.desired),
            "start": None if self.start is None else _pose(self.start),
            "pzt": self.pzt,
            "um": self.um,
            "duration_s": self.duration_s,
            "loops": {r.mode: _run_dict(r) for r in self.runs},
        }


def _pose(p: Sequence[float]) -> dict[str, float]:
    return dict(zip(POSE_FIELDS, (float(v) for v in p), strict=True))


def _run_dict(r: StepRun) -> dict[str, Any]:
    m, t = r.metrics, r.trace
    return {
        "settling_s": _pose(m.settling_s),
        "overshoot_percent": _pose(m.overshoot_percent),
        "final_error": _pose(m.final_error),
        "on_target_s": m.on_target_s,
        "trace": {
            "t_s": t.t_s.tolist(),
            **{f: t.true_pose[:, k].tolist() for k, f in enumerate(POSE_FIELDS)},
            "measured": {f: t.sensor_pose[:, k].tolist() for k, f in enumerate(POSE_FIELDS)},
            "strain_um": t.strain_um.tolist(),
        },
    }


def step(
    desired: Pose,
    loops: Sequence[LoopMode] = ("open", "closed"),
    duration_s: float = 0.3,
    seed: int = 1,
    pzt: int | None = None,
    um: float | None = None,
    start: Pose | None = None,
    config: ControllerConfig | None = None,
    sessions: Callable[[], StageSession] | None = None,
) -> StepResult:
    """The step response in each loop mode (pzt/um only label a PZT step); on
    ``sessions()`` (e.g. a GCS stage, from rest or ``start``) instead of the simulator."""
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ValueError("require duration_s > 0")
    if sessions is not None:
        origin = start if start is not None else Pose(0.0, 0.0, 0.0)
        runs = tuple(step_on(sessions(), desired, m, duration_s, origin) for m in loops)
        return StepResult(desired, pzt, um, duration_s, runs, start)
    runs = tuple(step_run(desired, m, duration_s, seed, None, config, start) for m in loops)
    return StepResult(desired, pzt, um, duration_s, runs, start)
