"""A PI GCS 2.0 client of our own, on plain sockets (no vendor library).

``Connection`` frames and serialises one TCP link (pipelining, timeouts, ``ERR?`` after a
missing answer, the out-of-band #24); ``Controller`` adds the typed commands the console
uses; ``errors`` turns GCS codes into typed exceptions. See ``docs/gcs.md``.
"""

from server.gcs.connection import Connection, parse_address
from server.gcs.controller import Controller, Query
from server.gcs.errors import (
    AnswerTimeoutError,
    ControllerError,
    GCSError,
    LinkError,
    ProtocolError,
    controller_error,
)

__all__ = [
    "AnswerTimeoutError",
    "Connection",
    "Controller",
    "ControllerError",
    "GCSError",
    "LinkError",
    "ProtocolError",
    "Query",
    "controller_error",
    "parse_address",
]
