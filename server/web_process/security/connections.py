"""The console's HTTP/1.1 connections: what a connection may hold, and how one is let go.

uvicorn's own cap (``limit_concurrency``) counts half-open request heads and websockets
alike and answers 503 to every request past it, HALT included: a page or a script that
opens a few hundred connections and sends half a head locks every operator out. Here:

- **A connection that has not sent a whole head makes way.** At the server's limit of open
  connections a new one evicts the oldest that is still waiting for its head (half-open,
  or idle between requests); only when every connection is busy with a request or a
  websocket is the new one closed. A head must be complete within ``HEAD_TIMEOUT_S`` and
  within ``MAX_HEADER_BYTES`` (431 otherwise: h11's own cap stops only a head that arrives
  in pieces).
- **Requests and websockets are admitted by the app** (``server.web_process.security.
  admission``), where HALT has a place no other traffic can take.
- **A refusal reaches its client.** A response that ends the connection while the client is
  still sending its body (a 413) is followed by a lingering close, as nginx does: the write
  side is shut, what still arrives is read and dropped for at most ``LINGER_S`` and
  ``LINGER_BYTES``, then the socket closes. Closing at once would make the kernel answer
  the unread body with a reset, which destroys the response in the client's buffer (httpx
  and requests then report a connection error instead of the 413 and its reason).
"""

from __future__ import annotations

import asyncio
import logging
import resource
import time
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

log = logging.getLogger(__name__)

HEAD_TIMEOUT_S = 5.0  # a request head (line and headers) must be complete within this
MAX_HEADER_BYTES = 16 * 1024
LINGER_S = 5.0
LINGER_BYTES = 64 * 1024 * 1024
_FD_SPARE = 128  # descriptors kept for the store, the stage link, viser, logs
_TOO_LARGE = (
    b"HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-type: application/json\r\n"
    b'connection: close\r\ncontent-length: 71\r\n\r\n{"detail": "request head over 16384 bytes", '
    b'"error": "HeadersTooLarge"}'
)


def connection_limit() -> int:
    """How many connections the web process keeps open at most: what its descriptors allow,
    after the soft limit is raised to the hard one (a container may fix both at 1024).
    Called once by the server at start (it changes the process's limit)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard == resource.RLIM_INFINITY or hard > soft:
        want = 65536 if hard == resource.RLIM_INFINITY else min(hard, 65536)
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
            soft = want
        except (ValueError, OSError) as exc:
            log.info("open-file limit stays %d: %s", soft, exc)
    return max(64, min(4096, soft - _FD_SPARE))


DEFAULT_MAX_CONNECTIONS = 900  # below a 1024-descriptor limit, when the server sets none


class _Lingering:
    """The transport as the request cycle sees it: ``close`` lingers while the client is
    still sending a body nobody will read (see the module docstring)."""

    def __init__(self, transport: asyncio.Transport, protocol: ConsoleH11) -> None:
        self._transport = transport
        self._protocol = protocol

    def close(self) -> None:
        self._protocol.close_lingering()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._transport, name)


class ConsoleH11(H11Protocol):
    """uvicorn's HTTP/1.1 protocol with the console's connection rules (module docstring)."""

    _head_timer: asyncio.TimerHandle | None = None
    _linger: asyncio.TimerHandle | None = None
    _lingered = 0
    _head_bytes = 0
    _opened_s = 0.0

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._raw = transport
        self.transport = _Lingering(transport, self)  # type: ignore[assignment]
        self._opened_s = time.monotonic()
        limit = getattr(self.config, "max_connections", DEFAULT_MAX_CONNECTIONS)
        if len(self.connections) > limit and not self._make_way():
            log.warning("%d connections, all busy: closing a new one", len(self.connections))
            transport.close()
            return
        self._arm_head_timer()

    def _make_way(self) -> bool:
        """Close the oldest connection still waiting for its head; False if there is none."""
        idle = [c for c in self.connections if isinstance(c, ConsoleH11) and c is not self
                and c.waiting_for_head()]  # fmt: skip
        if not idle:
            return False
        oldest = min(idle, key=lambda c: c._opened_s)
        oldest._raw.close()
        return True

    def waiting_for_head(self) -> bool:
        """No request under way: a half-open head, or idle between two requests."""
        return (self.cycle is None or self.cycle.response_complete) and self._linger is None

    # --- the head: its time and its size -------------------------------------------------

    def _arm_head_timer(self) -> None:
        self._disarm_head_timer()
        self._head_bytes = 0
        self._head_timer = self.loop.call_later(HEAD_TIMEOUT_S, self._head_timed_out)

    def _disarm_head_timer(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _head_timed_out(self) -> None:
        self._head_timer = None
        if self.waiting_for_head() and not self._raw.is_closing():
            self.conn.send(h11.ConnectionClosed())
            self._raw.close()

    def data_received(self, data: bytes) -> None:
        if self._linger is not None:  # the body of a refused request: read and dropped
            self._lingered += len(data)
            if self._lingered > LINGER_BYTES:
                self._end_linger()
            return
        if self._head_timer is not None:  # still in a head: count it before h11 parses it
            end = data.find(b"\r\n\r\n")
            self._head_bytes += len(data) if end < 0 else end
            if self._head_bytes > MAX_HEADER_BYTES:
                self._disarm_head_timer()
                self._raw.write(_TOO_LARGE)
                self.close_lingering(force=True)  # the rest of the head still comes
                return
        super().data_received(data)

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
        if not self._raw.is_closing() and self._linger is None:
            self._arm_head_timer()  # the next head on this connection has the same deadline

    # --- closing ------------------------------------------------------------------------

    def close_lingering(self, force: bool = False) -> None:
        """Close now unless the client is still sending a body (or ``force``): then shut the
        write side and read what it still sends, for a bounded time and size, then close."""
        raw = self._raw
        if raw.is_closing() or self._linger is not None:
            return
        if not force and self.conn.their_state is not h11.SEND_BODY:
            raw.close()
            return
        self._disarm_head_timer()
        self._lingered = 0
        self._linger = self.loop.call_later(LINGER_S, self._end_linger)
        if raw.can_write_eof():
            raw.write_eof()  # the response is out: a FIN after it, not a reset

    def _end_linger(self) -> None:
        if self._linger is not None:
            self._linger.cancel()
        self._linger = None
        self._raw.close()

    def eof_received(self) -> None:
        if self._linger is not None:  # the client stopped sending: close now
            self._end_linger()
            return
        super().eof_received()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm_head_timer()
        if self._linger is not None:
            self._linger.cancel()
            self._linger = None
        super().connection_lost(exc)
