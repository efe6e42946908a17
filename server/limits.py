"""Limits on what comes in, checked before any parsing: a stray script's 1 MB body costs
the console a header read, not a JSON decode and a 13 MB error page.

``BodyLimit`` answers 413 when ``Content-Length`` says too much, and cuts off a chunked body
the moment it passes the limit. ``uvicorn_limits`` are the server's own caps: header size,
idle keep-alive time and the number of connections.
"""

from __future__ import annotations

import asyncio
import json
from typing import Any

import h11
from starlette.types import ASGIApp, Message, Receive, Scope, Send
from uvicorn.protocols.http.h11_impl import H11Protocol

MAX_BODY_BYTES = 64 * 1024
MAX_HEADER_BYTES = 16 * 1024  # h11's cap on an incomplete request head
MAX_CONNECTIONS = 200  # beyond this uvicorn answers 503 instead of queueing
KEEP_ALIVE_S = 5.0
HEAD_TIMEOUT_S = 10.0  # a request head (line and headers) must be complete within this
MAX_ERRORS_SHOWN = 5  # a 422 lists at most this many reasons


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
        # Bodies are small by design: read the whole one (≤ max_bytes) before the app sees
        # it, so an oversized chunked body is refused unparsed too, then replay it.
        messages: list[Message] = []
        seen = 0
        while True:
            message = await receive()
            messages.append(message)
            if message["type"] != "http.request":
                break
            seen += len(message.get("body", b""))
            if seen > self.max_bytes:
                await self._refuse(send)
                return
            if not message.get("more_body", False):
                break
        replay = iter(messages)

        async def replayed() -> Message:
            return next(replay, None) or await receive()

        await self.app(scope, replayed, send)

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


class HeadTimeoutH11(H11Protocol):
    """uvicorn's HTTP/1.1 protocol with a deadline on every request head.

    uvicorn caps a head's size and the idle time between requests, not how long a head
    may take: a client sending a byte every few seconds would hold its connection (and a
    slot of ``limit_concurrency``) forever. Here each head has ``HEAD_TIMEOUT_S``.
    """

    _head_timer: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm_head_timer()

    def _arm_head_timer(self) -> None:
        self._disarm_head_timer()
        self._head_timer = self.loop.call_later(HEAD_TIMEOUT_S, self._head_timed_out)

    def _disarm_head_timer(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _head_timed_out(self) -> None:
        self._head_timer = None
        waiting = self.cycle is None or self.cycle.response_complete
        if waiting and not self.transport.is_closing():
            self.conn.send(h11.ConnectionClosed())
            self.transport.close()

    def handle_events(self) -> None:
        before = self.cycle
        super().handle_events()
        if self.cycle is not before:  # a complete head: the request is under way
            self._disarm_head_timer()

    def handle_websocket_upgrade(self, event: h11.Request) -> None:
        self._disarm_head_timer()
        super().handle_websocket_upgrade(event)

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing():
            self._arm_head_timer()  # the next head on this connection has the same deadline

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm_head_timer()
        super().connection_lost(exc)


def uvicorn_limits() -> dict[str, Any]:
    """Keyword arguments for ``uvicorn.Config``/``uvicorn.run``."""
    return {
        "http": HeadTimeoutH11,
        # No proxy headers: the event log names the real peer, never an X-Forwarded-For claim.
        "proxy_headers": False,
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
