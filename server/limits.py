"""Limits on what comes in, checked before any parsing: a stray script's 1 MB body costs
the console a header read, not a JSON decode and a 13 MB error page.

``BodyLimit`` answers 413 when ``Content-Length`` says too much, and cuts off a chunked body
the moment it passes the limit. ``uvicorn_limits`` are the server's own caps: header size,
idle keep-alive time and the number of connections.
"""

from __future__ import annotations

import json
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

MAX_BODY_BYTES = 64 * 1024
MAX_HEADER_BYTES = 16 * 1024  # h11's cap on an incomplete request head
MAX_CONNECTIONS = 200  # beyond this uvicorn answers 503 instead of queueing
KEEP_ALIVE_S = 5.0
MAX_ERRORS_SHOWN = 5  # a 422 lists at most this many reasons


class BodyTooLargeError(Exception):
    pass


class BodyLimit:
    """ASGI middleware: refuse request bodies over ``max_bytes`` with 413, unread."""

    def __init__(self, app: ASGIApp, max_bytes: int = MAX_BODY_BYTES) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    too_big = int(value) > self.max_bytes
                except ValueError:
                    too_big = True  # an unreadable length is refused like an oversized one
                if too_big:
                    await self._refuse(send)
                    return
        seen = 0
        started = False

        async def counted() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    raise BodyTooLargeError
            return message

        async def tracking(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counted, tracking)
        except BodyTooLargeError:
            if not started:
                await self._refuse(send)

    async def _refuse(self, send: Send) -> None:
        body = json.dumps(
            {"detail": f"request body over {self.max_bytes} bytes", "error": "PayloadTooLarge"}
        ).encode()
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                    (b"connection", b"close"),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})


def uvicorn_limits() -> dict[str, Any]:
    """Keyword arguments for ``uvicorn.Config``/``uvicorn.run``."""
    return {
        "h11_max_incomplete_event_size": MAX_HEADER_BYTES,
        "limit_concurrency": MAX_CONNECTIONS,
        "timeout_keep_alive": KEEP_ALIVE_S,
    }


def brief_errors(errors: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A 422's reasons without the input that caused them (never echo a body back)."""
    return [
        {k: v for k, v in e.items() if k in ("type", "loc", "msg")}
        for e in errors[:MAX_ERRORS_SHOWN]
    ]
