"""Everything the stage or the loop refuses, as one small hierarchy.

Each class carries its HTTP status, mapped once by the web process; the wire between the
processes carries them by name (``server.wire.codec``), so a refusal raised in the stage
process is raised again, as the same class, on the web side.
"""

from __future__ import annotations

from typing import ClassVar

from sim.workspace import Violation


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


class ControlError(StageError):
    """Refused because another operator holds control: take it explicitly to act."""

    status_code = 409


class CalibrationError(StageError):
    """A model that cannot control this stage over its stroke (``sim.model_fitness``)."""

    status_code = 409
