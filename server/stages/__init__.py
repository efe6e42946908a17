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
from typing import TYPE_CHECKING, ClassVar, Literal, Protocol, cast, runtime_checkable

import numpy as np

from sim.types import Actuators, FloatArray, Pose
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
    controller_record_hz: float = 0.0  # the device's own data recorder (GCS: DRR?); 0: none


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


RecordState = Literal["pending", "armed", "reading", "complete", "failed", "cancelled"]
RECORD_BUSY: tuple[RecordState, ...] = ("pending", "armed", "reading")


@dataclass(frozen=True)
class ControllerRecord:
    """The device's own record of one move (GCS: ``DRR?``), as far as it has been read.

    Row ``k`` was sampled at ``t0_s + k / rate_hz`` on the clock of ``Readings.t_s`` (the
    console recorder's), ``t0_s`` being the moment the move's command reached the device,
    known to within ``t0_uncertainty_s`` (half the round trip that carried it)."""

    state: RecordState
    rate_hz: float  # from the device's own sample time (DRR?'s SAMPLE_TIME), nan until read
    t0_s: float
    t0_uncertainty_s: float
    names: tuple[str, ...]  # unit-suffixed columns: gauge_1_um, voltage_1_v, commanded_1_um
    sources: tuple[str, ...]  # what the device calls each column (DRR?'s NAME0, NAME1, ...)
    values: FloatArray  # (points read, len(names))
    points: int  # the record's length once known (on target plus a margin), else 0
    error: str | None = None

    @property
    def complete(self) -> bool:
        return self.state == "complete"

    def times_s(self) -> FloatArray:
        """``t_s`` of each row read, on the console recorder's clock."""
        return self.t0_s + np.arange(len(self.values)) / self.rate_hz


@runtime_checkable
class RecordingStage(Protocol):
    """An optional capability: the device records a move at its servo rate by itself.

    Every method is thread-safe; requests reach the loop thread's ``exchange`` through a
    queue, which arms the recorder in the tick that carries the move's command and reads
    the record back in bounded chunks, one per tick, inside that tick's one transaction.
    """

    def arm_record(self) -> int:
        """Ask for the next move's record; a ticket. FaultError while another is in progress."""
        ...

    def bind_record(
        self, ticket: int, move_id: int, targets_um: tuple[float, float, float] | None = None
    ) -> None:
        """Name the record by the move whose command it follows; with the move's
        feed-forward targets (µm), the record ends on target only after they went out."""
        ...

    def cancel_record(self, ticket: int) -> None:
        """The move was refused: arm nothing, or read nothing of what was armed."""
        ...

    def controller_record(self, move_id: int) -> ControllerRecord | None:
        """The move's record as read so far; None if it asked for none (or long ago)."""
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
