"""Step response of the stage: a PZT step or a pose step, end-effector open and closed loop.

The stage starts at rest (or held at ``start``); at t = 0 the controller gets the new
setpoint, and the run is recorded every servo period (10 kHz: the flexure modes show,
not aliased by the 1 kHz outer rate).

The commanded step of a DOF is the new setpoint less the one it was held at (``start``;
from rest, the pose read at rest), not less the pose read: in open loop that pose holds
the Jacobian's error, larger than a small step. A DOF is *stepped* when its commanded
step exceeds the controller's on-target tolerance. Each metric is taken on the true pose
(the simulator's truth; on hardware the probes, the best pose there is) and the overshoot
also on the probe readings, each against its own final value (mean of the last 10 %):

- settling: last time outside a band of 2 % of the commanded step (or the on-target
  tolerance, whichever is larger) around the final value;
- overshoot (DOF units): for a stepped DOF the largest excursion past the final value in
  the step's direction; for a DOF not stepped its peak deviation from its final value
  either way (cross-talk and noise);
- overshoot %: that excursion as a percentage of the commanded step, for stepped DOFs;
  0 % for a DOF not stepped, by definition (a percentage of no step means nothing);
- final error: true pose − desired at the end (in open loop, the Jacobian's error).

The probe readings carry 25 nm of noise each (x), so their overshoot has a floor of about
3σ over a run of readings; the truth's floor is the estimate's noise in closed loop.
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


Triple = tuple[float, float, float]


@dataclass(frozen=True)
class StepMetrics:
    """The figures of one step response; per-DOF triples (x µm, y µm, γ µrad); see the
    module docstring for each definition."""

    settling_s: Triple  # true pose; 0 when it never leaves the band
    overshoot_percent: Triple  # true pose; 0 for a DOF not stepped
    final_error: Pose  # true − desired at the end
    on_target_s: float | None  # first time from which the controller's ONT stays true
    commanded_step: Triple = (0.0, 0.0, 0.0)  # desired − the setpoint it was held at
    stepped: tuple[bool, bool, bool] = (False, False, False)  # |commanded step| > tolerance
    overshoot: Triple = (0.0, 0.0, 0.0)  # true pose, DOF units (peak deviation if not stepped)
    measured_overshoot_percent: Triple = (0.0, 0.0, 0.0)  # the same on the probe readings
    measured_overshoot: Triple = (0.0, 0.0, 0.0)


def _overshoot(y: FloatArray, step: float, stepped: bool) -> tuple[float, float]:
    """(excursion in the DOF's unit, % of the step) of one signal against its final value
    (mean of the last 10 %): past it in the step's direction when stepped, else either way."""
    final = float(y[-max(1, len(y) // 10) :].mean())
    if not stepped:
        return float(np.max(np.abs(y - final))), 0.0
    past = max(0.0, float(np.max(np.sign(step) * (y - final))))
    return past, past / abs(step) * 100.0


def _settling(t_s: FloatArray, y: FloatArray, band: float) -> float:
    """Last time outside ``band`` around the final value (0 if never outside)."""
    final = y[-max(1, len(y) // 10) :].mean()
    outside = np.nonzero(np.abs(y - final) > band)[0]
    return float(t_s[outside[-1]]) if len(outside) else 0.0


def _on_target_s(t_s: FloatArray, on_target: FloatArray) -> float | None:
    """First time from which the controller's on-target stays true (None: not at the end)."""
    off = np.nonzero(on_target < 0.5)[0]
    if len(off) == 0:
        return 0.0
    if off[-1] + 1 < len(t_s):
        return float(t_s[off[-1] + 1])
    return None


def _metrics(trace: Series, start: FloatArray, desired: Pose, tol: Sequence[float]) -> StepMetrics:
    """The metrics of ``trace``, a step from the setpoint ``start`` to ``desired``."""
    steps = [float(desired[k] - start[k]) for k in range(3)]
    stepped = [abs(steps[k]) > max(tol[k], _MIN_STEP) for k in range(3)]
    settling, true_os, meas_os = [], [], []
    for k in range(3):
        band = max(_BAND_FRACTION * abs(steps[k]), tol[k])
        settling.append(_settling(trace.t_s, trace.true_pose[:, k], band))
        true_os.append(_overshoot(trace.true_pose[:, k], steps[k], stepped[k]))
        meas_os.append(_overshoot(trace.sensor_pose[:, k], steps[k], stepped[k]))
    return StepMetrics(
        settling_s=(settling[0], settling[1], settling[2]),
        overshoot_percent=(true_os[0][1], true_os[1][1], true_os[2][1]),
        final_error=Pose(*(trace.true_pose[-1] - np.array(desired)).tolist()),
        on_target_s=_on_target_s(trace.t_s, trace.on_target),
        commanded_step=(steps[0], steps[1], steps[2]),
        stepped=(stepped[0], stepped[1], stepped[2]),
        overshoot=(true_os[0][0], true_os[1][0], true_os[2][0]),
        measured_overshoot_percent=(meas_os[0][1], meas_os[1][1], meas_os[2][1]),
        measured_overshoot=(meas_os[0][0], meas_os[1][0], meas_os[2][0]),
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
    """The step response in one loop mode on any stage session, with its metrics: the
    commanded step is from ``start`` (the setpoint held), or from the pose read at rest."""
    trace, origin = step_series(session, desired, mode, duration_s, start)
    held = origin if start is None else np.asarray(start, dtype=np.float64)
    return StepRun(mode, trace, _metrics(trace, held, desired, session.tolerance))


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


def metrics_dict(m: StepMetrics) -> dict[str, Any]:
    """A step's figures as JSON, unit-keyed per DOF: the CLI's and a ``step`` run's alike."""
    return {
        "commanded_step": _pose(m.commanded_step),
        "stepped": dict(zip(POSE_FIELDS, m.stepped, strict=True)),
        "settling_s": _pose(m.settling_s),
        "overshoot_percent": _pose(m.overshoot_percent),
        "overshoot": _pose(m.overshoot),
        "measured_overshoot_percent": _pose(m.measured_overshoot_percent),
        "measured_overshoot": _pose(m.measured_overshoot),
        "final_error": _pose(m.final_error),
        "on_target_s": m.on_target_s,
    }


def _run_dict(r: StepRun) -> dict[str, Any]:
    t = r.trace
    return {
        **metrics_dict(r.metrics),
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
    params: PlantParams | None = None,
) -> StepResult:
    """The step response in each loop mode (pzt/um only label a PZT step); on
    ``sessions()`` (e.g. a GCS stage, from rest or ``start``) instead of the simulator,
    else on a simulated stage built from ``params``."""
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ValueError("require duration_s > 0")
    if sessions is not None:
        origin = start if start is not None else Pose(0.0, 0.0, 0.0)
        runs = tuple(step_on(sessions(), desired, m, duration_s, origin) for m in loops)
        return StepResult(desired, pzt, um, duration_s, runs, start)
    runs = tuple(step_run(desired, m, duration_s, seed, params, config, start) for m in loops)
    return StepResult(desired, pzt, um, duration_s, runs, start)
