"""The API's refusals as typed exceptions, one per HTTP status the console answers.

``RefusedError`` (409) carries the violations (which PZT, which limit); ``MoveTimeoutError``
(408) is also a builtin ``TimeoutError`` and ``DisconnectedError`` (503, or no answer at
all) a builtin ``ConnectionError``, so generic handlers catch them too.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from server.client.models import Violation


class ClientError(Exception):
    """Base of every error the client raises; ``status_code`` is None when nothing answered."""

    def __init__(
        self,
        message: str,
        *,
        status_code: int | None = None,
        error: str | None = None,
        detail: str | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.status_code = status_code
        self.error = error  # the server's name for it, e.g. "LimitError"
        self.detail = message if detail is None else detail  # the server's own words


class ProtocolError(ClientError):
    """The server answered something this client cannot read (a missing or mistyped field)."""


class RefusedError(ClientError):
    """409: the stage refused (unreachable pose, halted, faulted, held by a run)."""

    def __init__(
        self,
        message: str,
        *,
        violations: Sequence[Violation] = (),
        status_code: int | None = 409,
        error: str | None = None,
        detail: str | None = None,
    ) -> None:
        super().__init__(message, status_code=status_code, error=error, detail=detail)
        self.violations: tuple[Violation, ...] = tuple(violations)


class MoveTimeoutError(ClientError, TimeoutError):
    """408: a move with ``wait`` was not on target within its ``timeout_s``."""


class DisconnectedError(ClientError, ConnectionError):
    """503 (the stage is not connected) or the console itself did not answer."""


class UnauthorizedError(ClientError):
    """401 (or websocket close 1008): no valid token; set MICROSTAGE_TOKEN."""


class InvalidRequestError(ClientError):
    """422: the request itself is invalid (non-finite, out of range, unknown field)."""

    def __init__(self, message: str, *, reasons: Sequence[Any] = ()) -> None:
        super().__init__(message, status_code=422, error="ValidationError")
        self.reasons: tuple[Any, ...] = tuple(reasons)


class NotFoundError(ClientError):
    """404: no such run (or route)."""


class ServerError(ClientError):
    """Any other status: a bug or an unexpected state of the server."""


class RunTimeoutError(ClientError, TimeoutError):
    """A run was still running when ``wait_run``'s deadline passed (the run goes on)."""
