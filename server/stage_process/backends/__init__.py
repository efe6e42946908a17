"""The Stage boundary: raw I/O of the stage, actuator targets in, raw readings out.

A backend holds no kinematics and no end-effector control law; those live above it and
are shared by every backend. The inner PZT servo runs behind this boundary (on the PI
controller for hardware, in ``sim.plant`` for the simulated stage), and the eddy-current
probes cross it as three raw gaps in µm: the probe-to-pose transform sits above, in the
one kinematics object. A backend is a plug-in module found by name
(``server.stage_process.backends.registry``), as Klipper finds its kinematics.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from server.common.errors import DeviceError
from server.common.stage_info import ControllerRecord, StageInfo
from sim.types import Actuators, Pose

Triple = tuple[float, float, float]
Flags = tuple[bool, bool, bool]
_ALL = (True, True, True)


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


@runtime_checkable
class ServoStage(Protocol):
    """An optional capability: the device's servo (closed loop on its gauge) per actuator,
    read and switched by the operator. Called from the loop thread, between
    ticks, and only while the loop is halted (an axis closing its loop holds where it is,
    and the reset then takes the position the device holds)."""

    def servo_state(self) -> tuple[bool, bool, bool]:
        """Servo on per actuator, as last read."""
        ...

    def set_servo(self, servo_on: Mapping[int, bool]) -> None:
        """Switch actuators (index 0-2) on or off; DeviceError if the device refuses."""
        ...
