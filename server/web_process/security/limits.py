"""Limits on what comes in, checked before any parsing: a stray script's 1 MB body costs
the console a header read, not a JSON decode and a 13 MB error page.

``BodyLimit`` answers 413 when ``Content-Length`` says too much, and cuts off a chunked body
the moment it passes the limit (the connection then closes lingering, so the client reads
the 413: ``server.web_process.security.connections``). ``uvicorn_limits`` are the server's
own settings: the console's protocols, header size, idle keep-alive time.
"""

from __future__ import annotations

import json
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from server.web_process.framed_ws import ConsoleWebSocket
from server.web_process.security.connections import MAX_HEADER_BYTES, ConsoleH11

MAX_BODY_BYTES = 64 * 1024
KEEP_ALIVE_S = 5.0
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


def uvicorn_limits() -> dict[str, Any]:
    """Keyword arguments for ``uvicorn.Config``/``uvicorn.run``: the console's protocol
    (``server.web_process.security.connections``) and no ``limit_concurrency``, whose 503s
    reached HALT too; requests are admitted by ``server.web_process.security.admission``."""
    return {
        "http": ConsoleH11,
        # Lets ``/ws`` write one pre-encoded frame to all its clients (server.web_process.
        # framed_ws); every other websocket is uvicorn's sans-I/O one, unchanged.
        "ws": ConsoleWebSocket,
        # No per-client deflate: the shared frames go uncompressed (framed_ws says why).
        "ws_per_message_deflate": False,
        # No proxy headers: the event log names the real peer, never an X-Forwarded-For claim.
        "proxy_headers": False,
        "h11_max_incomplete_event_size": MAX_HEADER_BYTES,
        "timeout_keep_alive": KEEP_ALIVE_S,
    }


def brief_errors(errors: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A 422's reasons without the input that caused them (never echo a body back)."""
    return [
        {k: v for k, v in e.items() if k in ("type", "loc", "msg")}
        for e in errors[:MAX_ERRORS_SHOWN]
    ]
