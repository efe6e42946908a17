"""A typed Python client of the console: ``Client`` (blocking), ``AsyncClient`` (asyncio).

It speaks the REST API under ``/api`` and the ``/ws`` stream, returns frozen dataclasses
with units in every name, and raises the API's refusals as typed exceptions. It needs only
httpx and websockets; the ophyd-async device is ``server.client.ophyd`` (the ``[bluesky]``
extra). See docs/scripting.md.
"""

from server.client._calls import DEFAULT_URL, TOKEN_ENV
from server.client.aio import AsyncClient
from server.client.errors import (
    ClientError,
    DisconnectedError,
    InvalidRequestError,
    MoveTimeoutError,
    NotFoundError,
    ProtocolError,
    RefusedError,
    RunTimeoutError,
    ServerError,
    UnauthorizedError,
)
from server.client.models import (
    Ack,
    Actuators,
    CheckResult,
    Event,
    Health,
    MoveResult,
    Pose,
    State,
    Violation,
)
from server.client.runs import Run, RunPoint, RunSummary
from server.client.scans import (
    Scan,
    ScanLine,
    ScanRefusedError,
    ScanRequest,
    ScanVerification,
    ScanViolation,
)
from server.client.stream import AsyncStateStream, StateStream
from server.client.sync import Client

__all__ = [
    "DEFAULT_URL",
    "TOKEN_ENV",
    "Ack",
    "Actuators",
    "AsyncClient",
    "AsyncStateStream",
    "CheckResult",
    "Client",
    "ClientError",
    "DisconnectedError",
    "Event",
    "Health",
    "InvalidRequestError",
    "MoveResult",
    "MoveTimeoutError",
    "NotFoundError",
    "Pose",
    "ProtocolError",
    "RefusedError",
    "Run",
    "RunPoint",
    "RunSummary",
    "RunTimeoutError",
    "Scan",
    "ScanLine",
    "ScanRefusedError",
    "ScanRequest",
    "ScanVerification",
    "ScanViolation",
    "ServerError",
    "State",
    "StateStream",
    "UnauthorizedError",
    "Violation",
]
