"""The position controller of the paper's section 6 (Figure 6), run at the outer-loop rate.

Inverse-Jacobian feed-forward turns the desired pose into actuator targets for the inner
strain-gauge servo. With the end-effector loop closed, a PI on the eddy-current pose
error adjusts the desired coordinates (cmd = setpoint + Kp e + ∫Ki e) so that the
Jacobian's inaccuracy is driven out. Everything is scalar Python: at this size it is
several times faster than numpy, and one update must take well under 20 µs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from sim import paper
from sim.linear import LinearKinematics
from sim.plant.params import DEFAULT_STROKE
from sim.types import FloatArray, Pose
from sim.workspace import Reachability, StrokeRange, check

LoopMode = Literal["open", "closed"]
LOOP_MODES: tuple[LoopMode, ...] = ("open", "closed")
Triple = tuple[float, float, float]
Flags = tuple[bool, bool, bool]
# Outer integration waits until the servo error is within this many tolerances.
_GATE = 2.0
# Clipping by less than this is rounding at a limit one asked for, not saturation.
_SAT_UM = 1e-9
# On-target hysteresis: a settled axis drops out only beyond this many tolerances.
_HOLD_WINDOW = 2.0


def _default_jacobian() -> FloatArray:
    return paper.JACOBIAN_EXPERIMENTAL.copy()


@dataclass(frozen=True)
class ControllerConfig:
    """Gains and limits of the controller; per-DOF triples are (x_um, y_um, gamma_urad)."""

    jacobian: FloatArray = field(default_factory=_default_jacobian)
    stroke: StrokeRange = DEFAULT_STROKE
    rate_hz: float = 1000.0
    # Outer PI on the pose error: the integral is what removes the Jacobian's error; it
    # is kept ~10x below the inner servo's bandwidth (~60 Hz) so the loops do not fight.
    kp: Triple = (0.0, 0.0, 0.0)  # per unit pose error
    ki_per_s: Triple = (40.0, 40.0, 40.0)
    tolerance: Triple = (0.08, 0.04, 0.45)  # ~3σ of one eddy-current reading
    settle_s: float = 0.01

    def __post_init__(self) -> None:
        j = np.array(self.jacobian, dtype=np.float64)
        if j.shape != (3, 3) or not np.all(np.isfinite(j)):
            raise ValueError("jacobian must be a finite 3x3 matrix")
        j.setflags(write=False)
        object.__setattr__(self, "jacobian", j)
        if not self.rate_hz > 0:
            raise ValueError("require rate_hz > 0")
        if not self.settle_s >= 0:
            raise ValueError("require settle_s >= 0")
        for name in ("kp", "ki_per_s", "tolerance"):
            values = getattr(self, name)
            if len(values) != 3 or not all(np.isfinite(v) and v >= 0 for v in values):
                raise ValueError(f"{name} must be three finite values >= 0")


@dataclass(frozen=True)
class ControllerOutput:
    """One update's result: targets for the inner servo and the on-target flags."""

    targets_um: Triple  # actuator targets for the inner servo
    on_target: bool
    on_target_axes: Flags  # x, y, gamma (like PI's ONT?)
    saturated: Flags  # actuator target clipped at its stroke limit


class UnreachableError(ValueError):
    """A setpoint outside the stroke; ``reachability`` names the actuator and limit."""

    def __init__(self, reachability: Reachability) -> None:
        self.reachability = reachability
        worst = reachability.limiting
        detail = worst.describe() if worst is not None else "unreachable"
        super().__init__(f"pose {tuple(reachability.pose)} is unreachable: {detail}")


def _rows(m: FloatArray) -> tuple[Triple, Triple, Triple]:
    r = [[float(v) for v in row] for row in m]
    return ((r[0][0], r[0][1], r[0][2]), (r[1][0], r[1][1], r[1][2]), (r[2][0], r[2][1], r[2][2]))


def _mat_vec(m: tuple[Triple, Triple, Triple], v: Sequence[float]) -> Triple:
    a, b, c = m
    return (
        a[0] * v[0] + a[1] * v[1] + a[2] * v[2],
        b[0] * v[0] + b[1] * v[1] + b[2] * v[2],
        c[0] * v[0] + c[1] * v[1] + c[2] * v[2],
    )


class Controller:
    """Feed-forward through J⁻¹ plus the outer end-effector PI; see the module docstring."""

    def __init__(self, config: ControllerConfig | None = None) -> None:
        self.config = config if config is not None else ControllerConfig()
        self.kinematics = LinearKinematics(self.config.jacobian)
        self._j = _rows(self.kinematics.jacobian)
        self._jinv = _rows(self.kinematics.inverse_jacobian)
        self.mode: LoopMode = "open"
        self.reset()

    def reset(self) -> None:
        """Back to the rest setpoint, open loop, integrators and timers cleared."""
        self.mode = "open"
        self.setpoint = Pose(0.0, 0.0, 0.0)
        self._integ: list[float] = [0.0, 0.0, 0.0]
        self._last_error: Triple = (0.0, 0.0, 0.0)
        self._in_tol_s: list[float] = [0.0, 0.0, 0.0]
        self._targets: Triple = (0.0, 0.0, 0.0)

    @property
    def correction(self) -> Pose:
        """The outer loop's present adjustment of the desired pose (integral part)."""
        return Pose(*self._integ)

    def set_mode(self, mode: LoopMode) -> None:
        """Open or close the end-effector loop; the command does not jump either way."""
        if mode not in LOOP_MODES:
            raise ValueError(f"mode must be one of {LOOP_MODES}, got {mode!r}")
        if mode == self.mode:
            return
        kp = self.config.kp
        # The proportional part moves into (or out of) the integral, so cmd is continuous.
        sign = 1.0 if mode == "open" else -1.0
        for i in range(3):
            self._integ[i] += sign * kp[i] * self._last_error[i]
        self.mode = mode
        self._in_tol_s = [0.0, 0.0, 0.0]

    def check(self, pose: Pose) -> Reachability:
        """Dry run of a setpoint (as PI's VMO?): the actuators it needs and any violations."""
        if not all(np.isfinite(v) for v in pose):
            raise ValueError("pose must be finite")
        return check(self.kinematics, self.config.stroke, Pose(*pose))

    def set_setpoint(self, pose: Pose) -> None:
        """Move to pose; raises UnreachableError (and changes nothing) when out of stroke."""
        reach = self.check(pose)
        if not reach.reachable:
            raise UnreachableError(reach)
        self.setpoint = Pose(*(float(v) for v in pose))
        if self.mode == "open":
            self._integ = [0.0, 0.0, 0.0]  # the correction belonged to the old point
        self._in_tol_s = [0.0, 0.0, 0.0]
        # The servo is now behind the new feed-forward: the next update sees the move's
        # full servo error, so neither ONT nor the outer integral fires before arrival.
        lo, hi = self.config.stroke.min_um, self.config.stroke.max_um
        ff = _mat_vec(self._jinv, [self.setpoint[i] + self._integ[i] for i in range(3)])
        self._targets = (min(max(ff[0], lo), hi), min(max(ff[1], lo), hi), min(max(ff[2], lo), hi))

    def update(
        self, strain_um: Sequence[float], sensor_pose: Pose | None, dt_s: float
    ) -> ControllerOutput:
        """One outer-loop step: actuator targets and on-target flags for dt_s (s)."""
        cfg = self.config
        sp = self.setpoint
        closed = self.mode == "closed" and sensor_pose is not None
        err, trial, cmd = self._command(strain_um, sensor_pose if closed else None, dt_s)
        raw = _mat_vec(self._jinv, cmd)
        lo, hi = cfg.stroke.min_um, cfg.stroke.max_um
        targets = (min(max(raw[0], lo), hi), min(max(raw[1], lo), hi), min(max(raw[2], lo), hi))
        saturated = (
            abs(targets[0] - raw[0]) > _SAT_UM,
            abs(targets[1] - raw[1]) > _SAT_UM,
            abs(targets[2] - raw[2]) > _SAT_UM,
        )
        if closed and any(saturated):
            # Anti-windup by back-calculation: the integral is held to what the clipped
            # actuators can deliver, so it never winds up beyond the stroke.
            reach = _mat_vec(self._j, targets)
            self._integ = [reach[i] - sp[i] - cfg.kp[i] * err[i] for i in range(3)]
        else:
            self._integ = trial
        self._targets = targets
        flags = self._on_target(err, dt_s)
        return ControllerOutput(targets, all(flags), flags, saturated)

    def _command(
        self, strain_um: Sequence[float], sensor_pose: Pose | None, dt_s: float
    ) -> tuple[Sequence[float], list[float], list[float]]:
        """(error, trial integral, commanded pose). The error is the probes' in closed loop
        (sensor_pose given), else the servo's mapped to the end-effector through J."""
        cfg, sp, t = self.config, self.setpoint, self._targets
        servo_err = _mat_vec(
            self._j, (t[0] - strain_um[0], t[1] - strain_um[1], t[2] - strain_um[2])
        )
        if sensor_pose is None:
            return servo_err, list(self._integ), [sp[i] + self._integ[i] for i in range(3)]
        err = (sp[0] - sensor_pose[0], sp[1] - sensor_pose[1], sp[2] - sensor_pose[2])
        self._last_error = err
        # Integrate only once the actuators have (nearly) arrived: during the inner
        # servo's transient the pose error is not the Jacobian's, and would wind up.
        arrived = all(abs(servo_err[i]) <= _GATE * cfg.tolerance[i] for i in range(3))
        ki_dt = dt_s if arrived else 0.0
        trial = [self._integ[i] + cfg.ki_per_s[i] * ki_dt * err[i] for i in range(3)]
        return err, trial, [sp[i] + cfg.kp[i] * err[i] + trial[i] for i in range(3)]

    def _on_target(self, err: Sequence[float], dt_s: float) -> Flags:
        """Per-DOF |error| within tolerance for settle_s: the pose error from the probes in
        closed loop, else the servo error mapped to the end-effector through J."""
        tol, settle = self.config.tolerance, self.config.settle_s
        flags = []
        for i in range(3):
            # Once settled, an axis stays on target within a wider window: a single noisy
            # probe reading must not make ONT flicker.
            settled = self._in_tol_s[i] >= settle - 1e-12
            window = tol[i] * (_HOLD_WINDOW if settled else 1.0)
            inside = abs(err[i]) <= window
            self._in_tol_s[i] = self._in_tol_s[i] + dt_s if inside else 0.0
            flags.append(inside and self._in_tol_s[i] >= settle - 1e-12)
        return (flags[0], flags[1], flags[2])
