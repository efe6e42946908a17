"""Errors of the GCS 2.0 client: what the controller reported, and what the link did.

A controller error carries the GCS code, its text and the command that raised it; the
codes we meet have their own subclasses, so a caller can catch ``OutOfLimitsError``
rather than compare numbers. The texts are ours, written from the meaning of each code
(docs/gcs.md), not copied from a vendor table.
"""

from __future__ import annotations

from typing import ClassVar


class GCSError(Exception):
    """Base of everything the GCS client raises."""


class LinkError(GCSError):
    """The TCP link is closed, refused or broke in the middle of an exchange."""


class AnswerTimeoutError(GCSError):
    """A query got no (complete) answer in time, and ``ERR?`` then reported no error."""

    def __init__(self, command: str, timeout_s: float) -> None:
        super().__init__(f"no answer to {command!r} within {timeout_s:g} s")
        self.command = command
        self.timeout_s = timeout_s


class ProtocolError(GCSError):
    """An answer that does not parse as the query's answer (the stream is not trusted)."""


ERROR_TEXT: dict[int, str] = {
    0: "no error",
    1: "parameter syntax error",
    2: "unknown command",
    3: "command too long",
    5: "move not allowed: servo off or axis not referenced",
    7: "position out of limits",
    10: "controller stopped (STP, HLT or #24)",
    15: "invalid axis identifier",
    17: "parameter out of range",
    23: "illegal axis",
    24: "wrong number of parameters",
    26: "parameter missing",
    54: "unknown parameter",
    57: "data recorder table does not exist",
    58: "data recorder option does not exist",
    59: "data recorder source channel does not exist",
    60: "parameter protected: needs a higher command level",
    61: "not allowed while AutoZero runs",
    72: "motion commands not allowed while an analog input commands the axis",
    73: "not allowed while the wave generator runs",
    77: "not enough recorded data",
    79: "open-loop command not allowed while the servo is on",
    302: "voltage out of limits",
    303: "open-loop command not allowed while the servo is on",
}


def error_text(code: int) -> str:
    """The text of a GCS error code (``unknown error N`` for codes we do not list)."""
    return ERROR_TEXT.get(code, f"unknown error {code}")


class ControllerError(GCSError):
    """An error the controller reported through ``ERR?``: ``code``, ``text``, ``command``."""

    CODE: ClassVar[int | None] = None

    def __init__(self, code: int, command: str = "") -> None:
        self.code = code
        self.text = error_text(code)
        self.command = command
        where = f" after {command!r}" if command else ""
        super().__init__(f"GCS error {code}: {self.text}{where}")


class SyntaxGCSError(ControllerError):
    CODE = 1


class UnknownCommandError(ControllerError):
    CODE = 2


class ServoOffError(ControllerError):
    CODE = 5


class OutOfLimitsError(ControllerError):
    CODE = 7


class StoppedError(ControllerError):
    CODE = 10


class InvalidAxisError(ControllerError):
    CODE = 15


class OutOfRangeError(ControllerError):
    CODE = 17


class WrongArgumentCountError(ControllerError):
    CODE = 24


class UnknownParameterError(ControllerError):
    CODE = 54


class ProtectedParameterError(ControllerError):
    CODE = 60


class NotEnoughDataError(ControllerError):
    CODE = 77


_BY_CODE: dict[int, type[ControllerError]] = {
    cls.CODE: cls
    for cls in (
        SyntaxGCSError,
        UnknownCommandError,
        ServoOffError,
        OutOfLimitsError,
        StoppedError,
        InvalidAxisError,
        OutOfRangeError,
        WrongArgumentCountError,
        UnknownParameterError,
        ProtectedParameterError,
        NotEnoughDataError,
    )
    if cls.CODE is not None
}


def controller_error(code: int, command: str = "") -> ControllerError:
    """The typed exception for a GCS error code (``ControllerError`` for unlisted codes)."""
    return _BY_CODE.get(code, ControllerError)(code, command)
