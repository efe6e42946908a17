"""The position controller of the paper's section 6 (Figure 6), run at the outer-loop rate.

The arithmetic of one update is ``sim.control_law.control_law_step`` (shaped reference,
model-error estimate, inverse-Jacobian feed-forward, on-target); this module owns its
state and configuration: setpoints and their reachability, modes, parameters and their
validation. It imports neither numba nor the simulator, so the stage process of the
hardware does not load them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from sim import control_law as law
from sim.controller_config import ControllerConfig
from sim.linear import LinearKinematics
from sim.models import LinearModel, QuadraticModel
from sim.models import check as model_check
from sim.types import FloatArray, Pose
from sim.workspace import Reachability

Model = LinearModel | QuadraticModel

__all__ = [
    "LOOP_MODES",
    "Controller",
    "ControllerConfig",
    "ControllerOutput",
    "LoopMode",
    "UnreachableError",
]

# ``sim.plant.kernel._law_tick`` compiled: the law on views of one vector
# (``Controller.update_into``), registered by ``sim.plant.bind``; None in a process that
# never binds the simulator.
CompiledTick = Callable[..., float]
_compiled_tick: CompiledTick | None = None


def use_compiled_tick(tick: CompiledTick | None) -> None:
    """Register (or, with None, withdraw) the compiled ``Controller.update_into``."""
    global _compiled_tick
    _compiled_tick = tick


LoopMode = Literal["open", "closed"]
LOOP_MODES: tuple[LoopMode, ...] = ("open", "closed")
Triple = tuple[float, float, float]
Flags = tuple[bool, bool, bool]


@dataclass(frozen=True)
class ControllerOutput:
    """One update's result: targets for the inner servo, on-target flags and the terms
    that produced them (for the recorder)."""

    targets_um: Triple  # actuator targets for the inner servo
    on_target: bool
    on_target_axes: Flags  # x, y, gamma (like PI's ONT?)
    saturated: Flags  # actuator target clipped at its stroke limit
    reference: Pose = field(default=Pose(0.0, 0.0, 0.0))  # the shaped setpoint
    pose_estimate: Pose = field(default=Pose(0.0, 0.0, 0.0))  # filtered pose p̂
    correction: Pose = field(default=Pose(0.0, 0.0, 0.0))  # outer-loop term c

    @classmethod
    def from_vector(cls, out: law.Vector) -> ControllerOutput:
        """Read an output vector of ``sim.control_law`` (layout ``O_*``)."""
        o = [float(v) for v in out]
        ont = (o[9] > 0.5, o[10] > 0.5, o[11] > 0.5)
        return cls(
            (o[0], o[1], o[2]),
            ont[0] and ont[1] and ont[2],
            ont,
            (o[12] > 0.5, o[13] > 0.5, o[14] > 0.5),
            Pose(o[3], o[4], o[5]),
            Pose(o[6], o[7], o[8]),
            Pose(o[15], o[16], o[17]),
        )


class UnreachableError(ValueError):
    """A setpoint outside the stroke; ``reachability`` names the actuator and limit."""

    def __init__(self, reachability: Reachability) -> None:
        self.reachability = reachability
        worst = reachability.limiting
        detail = worst.describe() if worst is not None else "unreachable"
        super().__init__(f"pose {tuple(reachability.pose)} is unreachable: {detail}")


class Controller:
    """Shaped feed-forward through J⁻¹ plus the model-error outer loop; see the module.

    ``state`` is the control law's state vector (``sim.control_law.S_*``); a compiled
    runner may take it and hand it back with ``load_state``. It is a list while the law
    runs interpreted and becomes a float64 array at the first update once the compiled
    law is registered (``sim.control_law.use_compiled``, done by ``sim.plant.bind``).
    """

    def __init__(self, config: ControllerConfig | None = None) -> None:
        self.config = config if config is not None else ControllerConfig()
        self.kinematics = LinearKinematics(self.config.jacobian)
        # The model the setpoints go through (its linear part is config.jacobian): the law
        # is the constant-J one, so a non-linear model enters as the law-space goal.
        self.model: Model = LinearModel(self.config.jacobian)
        self.law_config: tuple[float, ...] = self.config.law_vector()
        self._law_array = np.array(self.law_config)
        self.mode: LoopMode = "open"
        self.reset()

    def reset(self) -> None:
        """Back to the rest setpoint, open loop, estimate and timers cleared."""
        self.mode = "open"
        self.setpoint = Pose(0.0, 0.0, 0.0)
        self.state: law.MutableVector = law.initial_state(self.setpoint)
        self._out: list[float] = [0.0] * law.N_OUT
        self._out_array = np.zeros(law.N_OUT)

    def configure(self, config: ControllerConfig, model: Model | None = None) -> None:
        """New parameters at run time; the move in progress, mode and estimate carry on.

        ``model`` (a calibration) replaces the kinematic model; its linear part must be
        ``config.jacobian``. Without it a linear model follows the config's Jacobian and
        a quadratic one is kept (its Jacobian cannot change here). A new stroke or model
        must still reach the present setpoint (else ``UnreachableError``, nothing changed).
        """
        if model is None:
            model = self.model if isinstance(self.model, QuadraticModel) else None
            model = model if model is not None else LinearModel(config.jacobian)
        linear = model.jacobian if isinstance(model, LinearModel) else model.linear
        if not np.array_equal(linear, config.jacobian):
            raise ValueError("the model's linear part must be the controller's Jacobian")
        reach = model_check(model, config.stroke, self.setpoint)
        if not reach.reachable:
            raise UnreachableError(reach)
        self.config = config
        self.kinematics = LinearKinematics(config.jacobian)
        self.model = model
        self.law_config = config.law_vector()
        self._law_array = np.array(self.law_config)
        if self._law_goal(self.setpoint) != self._goal():  # a new model: go there, shaped
            self.set_setpoint(self.setpoint)

    def _goal(self) -> Pose:
        st = self.state
        return Pose(float(st[law.S_GOAL]), float(st[law.S_GOAL + 1]), float(st[law.S_GOAL + 2]))

    def _law_goal(self, pose: Pose) -> Pose:
        """The law-space goal of a user setpoint: J·F⁻¹(p) in open loop, so the constant-J
        feed-forward (Figure 6) sends the actuators to the model's exact inverse F⁻¹(p).
        In closed loop p itself: the probe loop's estimate ê of (probe − J·gauge) holds
        the non-linear part, and its correction converges to J·F⁻¹(p) − p on its own."""
        if self.mode == "closed" or isinstance(self.model, LinearModel):
            return pose
        v = self.kinematics.forward(np.asarray(self.model.inverse_point(pose)))
        return Pose(float(v[0]), float(v[1]), float(v[2]))

    def _regoal(self) -> None:
        """Re-express the present setpoint's goal (a mode switch) without a jump: at
        rest the change goes into the correction (r + c, the command, unchanged); during
        a move the rest of the path is re-planned to the new goal."""
        goal = self._law_goal(self.setpoint)
        st = self.state
        if goal == self._goal():
            return
        remaining_s = float(st[law.S_T] - st[law.S_TAU])
        if remaining_s > 1e-12:
            law.plan_move(st, goal, remaining_s, (0.0, 0.0, 0.0))
            return
        here = [law.reference_state(st, i)[0] for i in range(3)]
        for i in range(3):
            st[law.S_CORR + i] = st[law.S_CORR + i] + here[i] - goal[i]
        law.plan_move(st, goal, 0.0, (0.0, 0.0, 0.0))

    def load_state(self, state: Sequence[float]) -> None:
        """Take back a state vector advanced elsewhere (the compiled kernel)."""
        if len(state) != law.N_STATE:
            raise ValueError(f"state needs {law.N_STATE} values, got {len(state)}")
        self.state = [float(v) for v in state]

    @property
    def correction(self) -> Pose:
        """The outer loop's present adjustment of the desired pose."""
        c = self.state[law.S_CORR : law.S_CORR + 3]
        return Pose(float(c[0]), float(c[1]), float(c[2]))

    @property
    def reference(self) -> Pose:
        """The shaped setpoint now (where the move has got to)."""
        return Pose(*(float(law.reference_state(self.state, i)[0]) for i in range(3)))

    @property
    def moving(self) -> bool:
        """True while the shaped reference has not reached the setpoint, or a stream runs."""
        st = self.state
        return bool(st[law.S_TAU] < st[law.S_T] - 1e-12 or st[law.S_STREAM] > 0.5)

    @property
    def streaming(self) -> bool:
        """True while the reference is streamed (``start_stream`` … ``end_stream``)."""
        return bool(self.state[law.S_STREAM] > 0.5)

    def start_stream(
        self,
        start: Pose,
        lag_s: Triple = (0.0, 0.0, 0.0),
        lag2_s2: Triple = (0.0, 0.0, 0.0),
        correction_per_s: float | None = None,
    ) -> None:
        """Follow a reference given per update (``stream``) from ``start``, at rest.

        ``lag_s``, ``lag2_s2`` (per DOF, s and s²) are m₁, m₂ of the inverse-model
        feed-forward r + m₁ ṙ + m₂ r̈ (``sim.control_law``; zero: none).
        ``correction_per_s`` is the closed loop's correction rate during the stream (None:
        the configuration's ``ki_per_s``), refused like the configuration's if the
        validation model finds it unstable. ``start`` must be the present reference within
        the on-target tolerance, so the command never jumps; a new setpoint, ``hold`` or
        ``end_stream`` ends the stream.
        """
        if self.moving:
            raise ValueError("a stream starts at rest: a move or stream is in progress")
        ki = self.config.ki_per_s
        if correction_per_s is not None:  # validated as the configuration's rate is
            ki = replace(self.config, ki_per_s=correction_per_s).ki_per_s
        ff = [tuple(float(v) for v in lag_s), tuple(float(v) for v in lag2_s2)]
        if any(len(f) != 3 or not all(math.isfinite(v) for v in f) for f in ff):
            raise ValueError("lag_s and lag2_s2 must be three finite numbers each")
        here, tol = self.reference, self.config.tolerance
        if not all(abs(float(a) - b) <= t for a, b, t in zip(start, here, tol, strict=True)):
            raise ValueError(
                f"a stream must start at the reference {tuple(here)}, within the on-target "
                f"tolerance {tol}; it starts at {tuple(start)}"
            )
        st = self.state
        for i in range(3):
            st[law.S_SPOS + i] = float(start[i])
            st[law.S_SVEL + i] = st[law.S_SACC + i] = 0.0
            st[law.S_FF1 + i], st[law.S_FF2 + i] = ff[0][i], ff[1][i]
            st[law.S_WIN + i] = 0.0
        st[law.S_KI] = ki
        st[law.S_STREAM] = 1.0

    def stream(
        self, position: Sequence[float], velocity: Sequence[float], acceleration: Sequence[float]
    ) -> None:
        """The reference for the next ``update``: position (x µm, y µm, γ µrad), velocity
        (per s) and acceleration (per s²) of the path at this update's time."""
        st = self.state
        if not st[law.S_STREAM] > 0.5:
            raise ValueError("no stream: call start_stream first")
        st[law.S_SPOS], st[law.S_SPOS + 1], st[law.S_SPOS + 2] = position
        st[law.S_SVEL], st[law.S_SVEL + 1], st[law.S_SVEL + 2] = velocity
        st[law.S_SACC], st[law.S_SACC + 1], st[law.S_SACC + 2] = acceleration

    def end_stream(self) -> None:
        """Hold at the last streamed reference: the setpoint, and on-target logic again."""
        if not self.streaming:
            raise ValueError("no stream to end")
        self.hold()

    def set_mode(self, mode: LoopMode) -> None:
        """Open or close the end-effector loop; the command does not jump either way (the
        correction is continuous: held in open loop, then eased towards −ê when closed)."""
        if mode not in LOOP_MODES:
            raise ValueError(f"mode must be one of {LOOP_MODES}, got {mode!r}")
        if mode == self.mode:
            return
        if self.streaming:
            raise ValueError("the loop cannot be switched during a stream; end it first")
        self.mode = mode
        self.state[law.S_CLOSED] = 1.0 if mode == "closed" else 0.0
        for i in range(3):
            self.state[law.S_WIN + i] = 0.0
        self._regoal()

    def check(self, pose: Pose) -> Reachability:
        """Dry run of a setpoint (as PI's VMO?) through the model's exact inverse: the
        actuators it needs and any violations."""
        if not all(math.isfinite(v) for v in pose):
            raise ValueError("pose must be finite")
        return model_check(self.model, self.config.stroke, Pose(*pose))

    def set_setpoint(self, pose: Pose) -> None:
        """Move to pose along a shaped path; raises UnreachableError (and changes nothing)
        when out of stroke. The straight path in pose space is straight in actuator space,
        so every point on it is reachable too."""
        reach = self.check(pose)
        if not reach.reachable:
            raise UnreachableError(reach)
        self.setpoint = Pose(*(float(v) for v in pose))
        st, cfg = self.state, self.config
        offset = [0.0, 0.0, 0.0]
        if self.mode == "open":  # the correction belonged to the old point: fold it into
            offset = [st[law.S_CORR + i] for i in range(3)]  # the path, not a jump
            for i in range(3):
                st[law.S_CORR + i] = 0.0
        goal = self._law_goal(self.setpoint)
        start = [law.reference_state(st, i)[0] + offset[i] for i in range(3)]
        move = self.kinematics.inverse(np.subtract(goal, start))
        distance_um = float(np.abs(move).max())
        duration = cfg.move_duration_s(distance_um)
        law.plan_move(st, goal, duration, offset)

    def hold(self) -> None:
        """Stop the move where the reference is now (as GCS's STP, without a halt)."""
        here = self.reference
        user = here
        if self.mode == "open" and isinstance(self.model, QuadraticModel):
            user_v = self.model.forward(self.kinematics.inverse(np.asarray(here)))
            user = Pose(*(float(v) for v in user_v))  # back from law space: F(J⁻¹ r)
        self.setpoint = user
        law.plan_move(self.state, here, 0.0, (0.0, 0.0, 0.0))

    def update(
        self, strain_um: Sequence[float], sensor_pose: Pose | None, dt_s: float
    ) -> ControllerOutput:
        """One outer-loop step: actuator targets and on-target flags for dt_s (s)."""
        fast = law.compiled_step
        if fast is not None:
            st = self.state
            if not isinstance(st, np.ndarray):  # once after a reset or load_state
                st = self.state = np.array(st, dtype=np.float64)
            g, p = strain_um, sensor_pose if sensor_pose is not None else _ZERO
            fast(st, self._law_array, self._out_array, float(g[0]), float(g[1]), float(g[2]),
                 sensor_pose is not None, float(p[0]), float(p[1]), float(p[2]),
                 float(dt_s))  # fmt: skip
            out = self._out_array.tolist()
        else:
            out = self._out
            has = sensor_pose is not None
            pose = sensor_pose if sensor_pose is not None else _ZERO
            law.control_law_step(self.state, self.law_config, strain_um, pose, has, dt_s, out)
        ont = (out[9] > 0.5, out[10] > 0.5, out[11] > 0.5)
        return ControllerOutput(
            (out[0], out[1], out[2]),
            ont[0] and ont[1] and ont[2],
            ont,
            (out[12] > 0.5, out[13] > 0.5, out[14] > 0.5),
            Pose(out[3], out[4], out[5]),
            Pose(out[6], out[7], out[8]),
            Pose(out[15], out[16], out[17]),
        )

    def update_into(
        self,
        v: FloatArray,
        strain_at: int,
        sensor_at: int,
        has_sensor: bool,
        dt_s: float,
        out_at: int,
    ) -> bool:
        """``update`` on one vector, for the server's per-tick path (no objects built): the
        gauges (µm) at v[strain_at:+3], the probes' pose at v[sensor_at:+3] (read when
        has_sensor); writes the output vector (``sim.control_law.O_*``) at v[out_at:] and
        after it 1.0 when all three axes are on target (else 0.0), and returns that flag."""
        fast = _compiled_tick
        if fast is not None:
            st = self.state
            if not isinstance(st, np.ndarray):  # once after a reset or load_state
                st = self.state = np.array(st, dtype=np.float64)
            return bool(
                fast(st, self._law_array, v, strain_at, sensor_at, has_sensor, dt_s, out_at)
            )
        out = self._out
        strain = v[strain_at : strain_at + 3].tolist()
        pose = v[sensor_at : sensor_at + 3].tolist() if has_sensor else _ZERO
        law.control_law_step(self.state, self.law_config, strain, pose, has_sensor, dt_s, out)
        on_target = out[9] > 0.5 and out[10] > 0.5 and out[11] > 0.5
        v[out_at : out_at + law.N_OUT] = out
        v[out_at + law.N_OUT] = 1.0 if on_target else 0.0
        return on_target


_ZERO = (0.0, 0.0, 0.0)
