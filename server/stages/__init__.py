"""The Stage boundary: raw I/O of the stage, actuator targets in, raw readings out.

A backend holds no kinematics and no end-effector control law; those live above it and
are shared by every backend. The inner PZT servo runs behind this boundary (on the PI
controller for hardware, in ``sim.plant`` for the simulated stage), and the eddy-current
probes cross it as three raw gaps in µm: the probe-to-pose transform sits above, in the
one kinematics object. Backends are modules of this package found by name
(``server/stages/NAME.py`` with a ``create(settings)``), as Klipper finds its kinematics.
Errors form one small hierarchy whose members carry their HTTP status, mapped once in
``server.app``.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, Protocol, cast

from sim.types import Actuators, Pose
from sim.workspace import StrokeRange, Violation

if TYPE_CHECKING:
    from server.settings import Settings

Triple = tuple[float, float, float]
Flags = tuple[bool, bool, bool]
_ALL = (True, True, True)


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


class DeviceError(StageError):
    """An error the device itself reported (a GCS error code and its text)."""

    status_code = 502

    def __init__(self, code: int, text: str, command: str = "") -> None:
        where = f" after {command!r}" if command else ""
        super().__init__(f"device error {code}{where}: {text}")
        self.code = code
        self.text = text
        self.command = command


@dataclass(frozen=True)
class StageInfo:
    """What a backend is and offers: stroke (µm), probe inputs, rates, device identity."""

    kind: str
    stroke: StrokeRange
    servo_rate_hz: float  # the inner servo, on the device side
    max_rate_hz: float  # the fastest exchange rate it sustains: the loop runs no faster
    probe_channels: tuple[str, ...]  # names of the three eddy-current inputs; () if none
    has_truth: bool  # only a simulator knows the true pose
    identity: str = ""  # e.g. the controller's *IDN? answer
    description: str = ""


@dataclass(frozen=True)
class Readings:
    """One reading of the stage after an exchange; ``None`` where a sensor is absent."""

    t_s: float
    strain_um: Triple  # strain-gauge extensions (GCS: POS?)
    voltage_v: Triple  # amplifier outputs (GCS: VOL?)
    probe_um: Triple | None  # raw eddy-current gaps (GCS: TSP? on the probe channels)
    on_target: Flags = _ALL  # device-side, per actuator (GCS: ONT?)
    servo_on: Flags = _ALL
    device_error: DeviceError | None = None
    true_pose: Pose | None = None  # simulator only
    true_l_um: Triple | None = None  # simulator only


class Stage(Protocol):
    """A backend, driven by the control loop thread; only ``emergency_stop`` is thread-safe."""

    info: StageInfo

    def connect(self) -> Readings:
        """Open the device (I/O happens here, never in the constructor); the first readings."""
        ...

    def close(self) -> None:
        """Release the device; it is left holding its position."""
        ...

    def exchange(self, targets_um: Actuators | None, dt_s: float) -> Readings:
        """Write targets (``None``: command nothing), let ``dt_s`` pass, read back.

        Raises NotConnectedError on a lost link and DeviceError for a reported error.
        """
        ...

    def held_targets(self) -> Actuators:
        """The targets the device holds now: start-up, reconnect and reset begin here."""
        ...

    def emergency_stop(self) -> None:
        """Stop all motion where it is, from any thread, out of band (GCS: #24).

        The stop latches: later targets are ignored (held where it stopped) until ``rearm``,
        so a target computed in the tick the stop overtook cannot restart the motion.
        """
        ...

    def rearm(self) -> None:
        """Accept targets again after an emergency stop (the loop's reset)."""
        ...


class StageModule(Protocol):
    def create(self, settings: Settings) -> Stage: ...


def available() -> tuple[str, ...]:
    """Names of the backend modules in this package."""
    return tuple(sorted(m.name for m in pkgutil.iter_modules(__path__) if not m.ispkg))


def make_stage(settings: Settings) -> Stage:
    """The backend named by ``settings.stage``: ``server.stages.<name>.create(settings)``."""
    if settings.stage not in available():
        raise ValueError(f"unknown stage {settings.stage!r}; available: {', '.join(available())}")
    module = cast(StageModule, importlib.import_module(f"{__name__}.{settings.stage}"))
    return module.create(settings)
