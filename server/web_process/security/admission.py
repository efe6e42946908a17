"""Requests and websockets admitted by the app, so that HALT always has a place.

Ordinary HTTP requests under way at once are capped at ``MAX_REQUESTS`` (past it: 503,
``Retry-After: 1``) and websockets (``/ws`` viewers, 3D views) at ``MAX_WEBSOCKETS`` (past
it: closed with 1013, try again later), each apart, so a flood of one kind never takes
another's place. ``POST /api/halt`` is counted nowhere and refused never: no other traffic
can take its place. A page that has its ``/ws`` open can halt over it too
(``server.web_process.api.ws``), needing no new connection at all.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass

from starlette.types import ASGIApp, Receive, Scope, Send

log = logging.getLogger(__name__)

MAX_REQUESTS = 256
MAX_WEBSOCKETS = 256
HALT = ("POST", "/api/halt")


@dataclass
class Counts:
    requests: int = 0
    websockets: int = 0


class Admission:
    """ASGI middleware: the caps of the module docstring, HALT exempt."""

    def __init__(
        self, app: ASGIApp, max_requests: int | None = None, max_websockets: int | None = None
    ) -> None:
        self.app = app
        self.max_requests = MAX_REQUESTS if max_requests is None else max_requests
        self.max_websockets = MAX_WEBSOCKETS if max_websockets is None else max_websockets
        self.counts = Counts()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        kind = scope["type"]
        if kind == "http" and (scope.get("method"), scope.get("path")) == HALT:
            await self.app(scope, receive, send)
            return
        if kind == "http":
            if self.counts.requests >= self.max_requests:
                await _busy(send, f"{self.counts.requests} requests under way")
                return
            self.counts.requests += 1
            try:
                await self.app(scope, receive, send)
            finally:
                self.counts.requests -= 1
            return
        if kind == "websocket":
            if self.counts.websockets >= self.max_websockets:
                log.warning("websocket refused: %d open", self.counts.websockets)
                await send({"type": "websocket.close", "code": 1013, "reason": "too many viewers"})
                return
            self.counts.websockets += 1
            try:
                await self.app(scope, receive, send)
            finally:
                self.counts.websockets -= 1
            return
        await self.app(scope, receive, send)


async def _busy(send: Send, why: str) -> None:
    body = json.dumps({"detail": f"the console is busy ({why}); try again",
                       "error": "Busy"}).encode()  # fmt: skip
    await send({
        "type": "http.response.start",
        "status": 503,
        "headers": [(b"content-type", b"application/json"), (b"retry-after", b"1"),
                    (b"content-length", str(len(body)).encode())],
    })  # fmt: skip
    await send({"type": "http.response.body", "body": body})
