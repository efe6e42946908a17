"""The Stage boundary: raw I/O of the stage, actuator targets in, readings out.

A backend holds no kinematics and no end-effector control law; those live above it and
are shared by every backend. The inner PZT servo runs behind this boundary (on the PI
controller for hardware, in ``sim.plant`` for the simulated stage). Errors form one small
hierarchy whose members carry their HTTP status, mapped once in ``server.api``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, Protocol

from sim.types import Actuators, Pose
from sim.workspace import StrokeRange, Violation

if TYPE_CHECKING:
    from server.settings import Settings

Triple = tuple[float, float, float]


class StageError(Exception):
    """Base of everything the stage or the loop refuses; ``status_code`` is its HTTP status."""

    status_code: ClassVar[int] = 500


class LimitError(StageError):
    """A pose or target outside the workspace: names the actuator and the limit."""

    status_code = 409

    def __init__(self, message: str, violations: tuple[Violation, ...] = ()) -> None:
        super().__init__(message)
        self.violations = violations


class FaultError(StageError):
    """Motion refused because the stage is faulted, halted or busy until a reset or release."""

    status_code = 409


class NotConnectedError(StageError):
    """The backend has lost (or never had) its connection to the device."""

    status_code = 503


class SettleTimeoutError(StageError):
    """A waited-for move did not come on target in time."""

    status_code = 408


@dataclass(frozen=True)
class StageInfo:
    """What a backend is and offers: stroke range (µm), sensors, inner servo rate."""

    kind: str
    stroke: StrokeRange
    servo_rate_hz: float
    has_end_effector_sensor: bool
    has_truth: bool  # only a simulator knows the true pose
    description: str = ""


@dataclass(frozen=True)
class Readings:
    """One reading of the stage after an exchange; ``None`` where a sensor is absent."""

    t_s: float
    strain_um: Triple
    voltage_v: Triple
    sensor_pose: Pose | None
    true_pose: Pose | None = None
    true_l_um: Triple | None = None
    servo_on: tuple[bool, bool, bool] = (True, True, True)


class Stage(Protocol):
    """A stage backend, driven by the control loop thread only (not thread-safe)."""

    info: StageInfo

    def connect(self) -> Readings:
        """Open the device (or the model); returns the first readings."""
        ...

    def close(self) -> None:
        """Release the device; the stage is left holding its position."""
        ...

    def exchange(self, targets_um: Actuators, dt_s: float) -> Readings:
        """Write actuator targets, let ``dt_s`` pass (advance or wait), read back."""
        ...

    def halt(self) -> Readings:
        """Stop where it is, on the device side; returns the readings at the stop."""
        ...


def make_stage(settings: Settings) -> Stage:
    """The backend named by ``settings.stage``."""
    if settings.stage == "sim":
        from server.stages.sim import SimStage

        return SimStage(seed=settings.seed, rate_hz=settings.loop_hz)
    raise ValueError(f"unknown stage kind {settings.stage!r}")
