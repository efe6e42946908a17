"""One experiment engine: each of the paper's protocols, written once against a session.

A ``StageSession`` is what a lab script has of a stage: command a pose, wait for the
controller's on-target, let time pass, read the stage, record a stretch of it, switch the
end-effector loop. The simulator's compiled stepper (``sim.engine_kernel``), the console's
control loop on any backend (``server.stage_process.session``: the simulator on the virtual
clock, the GCS emulator or real hardware in real time) and the stage process's run
manager all provide it, so Tables II/III, the Figure 5 sweeps, the step response and the
eq. 5 identification exist once. Time, threads and cancellation live in the session.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import numpy as np

from sim.types import POSE_FIELDS, FloatArray, Pose

if TYPE_CHECKING:  # sim.calibration is imported by the protocols that fit: Tables II/III
    from numpy.typing import ArrayLike  # and the step response do not load it (~5 ms)

    from sim.calibration import Calibration, DesignName
    from sim.controller import LoopMode
    from sim.models import ModelKind
    from sim.workspace import StrokeRange

Triple = tuple[float, float, float]
READING_PERIOD_S = 0.001  # the DS1104 sampling the probes
CALIBRATION_SETTLE_S = 0.05  # the servo settles a 10 µm jump in ~20 ms


class PoseMap(Protocol):
    """The session's kinematics: actuator extensions (µm) to pose, eq. 5 or a calibration."""

    def forward(self, l_um: ArrayLike) -> FloatArray: ...


class Reading(NamedTuple):
    """One look at the stage: the probes' pose (None without probes), the truth (None
    but on a simulator), the strain gauges (µm) and the controller's on-target."""

    t_s: float
    measured: Pose | None
    true: Pose | None
    strain_um: Triple
    on_target: bool
    mode: LoopMode | None = None  # the loop mode it was taken in, where the session knows


class ModeMismatchError(RuntimeError):
    """A point taken in another loop mode than its series': storing it would mislabel it."""


@dataclass(frozen=True)
class Series:
    """A recorded stretch: ``true_pose`` is the truth where the stage knows it, else the
    probes (hardware), so the step metrics read the best pose there is."""

    t_s: FloatArray  # (N,)
    true_pose: FloatArray  # (N, 3)
    sensor_pose: FloatArray  # (N, 3)
    strain_um: FloatArray  # (N, 3)
    on_target: FloatArray  # (N,) 1.0 when on target


class StageSession(Protocol):
    """The operations every protocol is written against (see the module docstring)."""

    @property
    def stroke(self) -> StrokeRange: ...

    @property
    def kinematics(self) -> PoseMap: ...

    @property
    def tolerance(self) -> Triple: ...

    def set_mode(self, mode: LoopMode) -> None: ...

    def move(self, pose: Pose) -> int: ...

    def wait_on_target(self, move_id: int, timeout_s: float) -> bool: ...

    def dwell(self, t_s: float) -> None: ...

    def read(self) -> Reading: ...

    def record(self, t_s: float) -> Series: ...


# Progress: (series name, index, count, the point's JSON-ready record).
OnPoint = Callable[[str, int, int, dict[str, Any]], None]


def _quiet(series: str, idx: int, n: int, record: dict[str, Any]) -> None:
    """No progress reporting (the CLI's default)."""


def pose_dict(p: Sequence[float] | FloatArray | None) -> dict[str, float] | None:
    if p is None:
        return None
    if len(p) != 3:
        raise ValueError(f"a pose has 3 values, got {len(p)}")
    return {"x_um": float(p[0]), "y_um": float(p[1]), "gamma_urad": float(p[2])}


def _abs_error(a: Pose | None, b: Pose) -> dict[str, float] | None:
    """|a − b| per DOF in plain floats: the same IEEE values as numpy's, without its
    per-call cost on three numbers (Tables II/III make one per point)."""
    if a is None:
        return None
    return {"x_um": abs(float(a[0]) - float(b[0])), "y_um": abs(float(a[1]) - float(b[1])),
            "gamma_urad": abs(float(a[2]) - float(b[2]))}  # fmt: skip


# --- Tables II/III -----------------------------------------------------------------


# After on target: the outer loop's estimate settles in ~0.15 s; twice that before reading.
POINT_SETTLE_S = 0.3


@dataclass(frozen=True)
class PointSettings:
    """How each point is visited (section 6's protocol, the same on every clock and stage):
    once the controller reports on target (at most ``timeout_s``; ONT?, its tolerance for
    its settling window), then ``settle_s`` more before the one reading. On target alone
    comes while the model-error estimate still averages the probes (~10 ms after a move;
    γ off by ~0.25 µrad, twice the paper's closed loop): the dwell lets it converge."""

    settle_s: float = POINT_SETTLE_S
    wait_on_target: bool = True
    timeout_s: float = 5.0


def point_record(desired: Pose, r: Reading, settled: bool) -> dict[str, Any]:
    """One row of Table II: desired, the probes, the truth, their errors."""
    return {
        "desired": pose_dict(desired),
        "measured": pose_dict(r.measured),
        "true": pose_dict(r.true),
        "abs_error": _abs_error(r.measured, desired),
        "true_abs_error": _abs_error(r.true, desired),
        "settled": settled,
        "t_s": r.t_s,
    }


def visit_points(
    session: StageSession,
    points: Sequence[Pose],
    mode: LoopMode,
    how: PointSettings,
    on_point: OnPoint = _quiet,
) -> list[dict[str, Any]]:
    """Tables II/III for one loop mode (section 6): each desired pose in turn, one probe
    reading once settled; the records in order."""
    session.set_mode(mode)
    records = []
    for idx, desired in enumerate(points):
        move_id = session.move(desired)
        settled = True
        if how.wait_on_target:
            settled = session.wait_on_target(move_id, how.timeout_s)
        if how.settle_s > 0:
            session.dwell(how.settle_s)
        r = session.read()
        if r.mode is not None and r.mode != mode:  # Table III must not mix the two loops
            raise ModeMismatchError(
                f"point {idx} of the {mode}-loop series was taken in {r.mode} loop"
            )
        record = point_record(desired, r, settled and (r.on_target or not how.wait_on_target))
        on_point(mode, idx, len(points), record)
        records.append(record)
    return records


def table3_mean(abs_errors: Sequence[Sequence[float]]) -> Pose:
    """Table III's reduction: the per-DOF mean of absolute errors (x µm, y µm, γ µrad)."""
    if not abs_errors:
        raise ValueError("require at least one point")
    return Pose(*np.mean(np.asarray(abs_errors, dtype=np.float64), axis=0).tolist())


def mean_abs_error(records: Sequence[dict[str, Any]], key: str) -> dict[str, float] | None:
    """Table III over point records: the mean of ``key`` ("abs_error" or
    "true_abs_error", dicts by pose field), None when no record has it."""
    rows = [r[key] for r in records if r.get(key) is not None]
    if not rows:
        return None
    return table3_mean([[e[f] for f in POSE_FIELDS] for e in rows])._asdict()


# --- measured pairs: Figure 5 sweeps and the calibration designs ------------------------


def measure(
    session: StageSession,
    targets_um: ArrayLike,
    settle_s: float = CALIBRATION_SETTLE_S,
    readings: int = 20,
    on_point: OnPoint = _quiet,
    series: str = "design",
) -> tuple[FloatArray, FloatArray]:
    """Hold each row of targets_um (n, 3) in open loop, then average ``readings`` gauge
    and probe readings 1 ms apart: (gauge extensions (n, 3) µm, probe poses (n, 3)).

    The open loop sends J⁻¹ of the commanded pose, so commanding kinematics.forward(l)
    puts the actuator targets at l on any stage.
    """
    if readings < 1:
        raise ValueError("require readings >= 1")
    targets = np.asarray(targets_um, dtype=np.float64)
    session.set_mode("open")
    l_rows, pose_rows = [], []
    for idx, l_um in enumerate(targets):
        pose = Pose(*(float(v) for v in session.kinematics.forward(l_um)))
        session.wait_on_target(session.move(pose), 5.0)
        session.dwell(settle_s)
        rs = []
        for _ in range(readings):
            session.dwell(READING_PERIOD_S)
            rs.append(session.read())
        if any(r.measured is None for r in rs):
            raise ValueError("the stage gives no probe readings: nothing to measure the pose")
        l_rows.append(np.mean([r.strain_um for r in rs], axis=0))
        pose_rows.append(np.mean([r.measured for r in rs if r.measured is not None], axis=0))
        record = {"target_um": l_um.tolist(), "l_um": l_rows[-1].tolist(),
                  "pose": pose_dict(pose_rows[-1])}  # fmt: skip
        on_point(series, idx, len(targets), record)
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
    from sim.calibration import random_design, sweep_design

    if design == "sweeps":
        return sweep_design(stroke, step_um, repeats)
    if design == "random":
        return random_design(stroke, n_random, seed)
    raise ValueError(f"unknown design {design!r}; expected 'sweeps' or 'random'")


@dataclass(frozen=True)
class CalibrationSettings:
    """A calibration run; every default is the CLI's."""

    design: DesignName = "sweeps"
    model: ModelKind = "linear"
    seed: int = 1
    n_random: int = 60
    step_um: float = 1.0
    repeats: int = 2
    readings: int = 20
    n_holdout: int = 40
    settle_s: float = CALIBRATION_SETTLE_S


def calibration_seeds(seed: int) -> tuple[int, int]:
    """Independent seeds for the design and the held-out points, both from ``seed``."""
    a, b = np.random.SeedSequence(seed).spawn(2)
    return int(a.generate_state(1)[0]), int(b.generate_state(1)[0])


def run_calibration(
    session: StageSession, s: CalibrationSettings, on_point: OnPoint = _quiet
) -> Calibration:
    """Visit the design, then held-out points, on one stage; fit and validate held out
    (``sim.calibration.calibrate``: eq. 5 against the identified model)."""
    from sim.calibration import calibrate, holdout_points

    design_seed, holdout_seed = calibration_seeds(s.seed)
    stroke = session.stroke
    targets = design_targets(s.design, stroke, design_seed, s.n_random, s.step_um, s.repeats)
    held = holdout_points(stroke, s.n_holdout, holdout_seed)
    l_fit, pose_fit = measure(session, targets, s.settle_s, s.readings, on_point, "design")
    l_out, pose_out = measure(session, held, s.settle_s, s.readings, on_point, "holdout")
    return calibrate(l_fit, pose_fit, l_out, pose_out, s.model, stroke)


# --- the step response --------------------------------------------------------------

PRESETTLE_S = 0.3


def step_series(
    session: StageSession,
    desired: Pose,
    mode: LoopMode,
    duration_s: float,
    start: Pose | None = None,
) -> tuple[Series, FloatArray]:
    """The response to a setpoint step in one loop mode, time from the command; and the
    pose it started from. From ``start`` (settled PRESETTLE_S first) or where it is."""
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ValueError("require duration_s > 0")
    session.set_mode(mode)
    if start is not None:
        session.move(start)
        session.dwell(PRESETTLE_S)
    r = session.read()
    origin = r.true if r.true is not None else r.measured
    if origin is None:
        raise ValueError("the stage gives no pose readings: no step response to record")
    session.move(desired)
    rec = session.record(duration_s)
    shifted = Series(rec.t_s - r.t_s, rec.true_pose, rec.sensor_pose, rec.strain_um,
                     rec.on_target)  # fmt: skip
    return shifted, np.asarray(origin, dtype=np.float64)
