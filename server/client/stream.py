"""The ``/ws`` stream as an iterator of ``State``: blocking (``StateStream``) and async.

The console pushes a state at its ``ws_hz`` (30 Hz by default; older unsent states are
dropped for a slow reader, so each one read is the newest) and events between them. The
iterators yield states; the events seen are kept, newest last, in ``stream.events``.

    with Client(url).stream() as states:
        for state in states:
            print(state.t_s, state.measured)
"""

from __future__ import annotations

import json
import time
from collections import deque
from collections.abc import AsyncIterator, Callable, Iterator, Mapping
from types import TracebackType
from typing import Any

from websockets.asyncio.client import ClientConnection as AsyncConnection
from websockets.asyncio.client import connect as async_connect
from websockets.exceptions import ConnectionClosed, InvalidStatus, WebSocketException
from websockets.sync.client import ClientConnection, connect

from server.client.errors import ClientError, DisconnectedError, ProtocolError, UnauthorizedError
from server.client.models import Event, State

EVENT_BACKLOG = 256
_POLICY_VIOLATION = 1008  # the console's close code for a missing or wrong token


def ws_url(http_url: str) -> str:
    """``http://host:port`` -> ``ws://host:port/ws`` (https -> wss)."""
    base = http_url.rstrip("/")
    if base.startswith("https://"):
        return "wss://" + base.removeprefix("https://") + "/ws"
    if base.startswith("http://"):
        return "ws://" + base.removeprefix("http://") + "/ws"
    raise ValueError(f"the console's URL must start with http:// or https://, got {http_url!r}")


def _state_or_event(text: str | bytes, events: deque[Event]) -> State | None:
    try:
        msg = json.loads(text)
    except ValueError as exc:
        raise ProtocolError(f"/ws sent a frame that is not JSON: {text[:200]!r}") from exc
    if not isinstance(msg, Mapping):
        raise ProtocolError(f"/ws sent {msg!r}, not an object")
    if msg.get("type") == "state":
        return State.from_json(msg.get("data"), "ws state")
    if msg.get("type") == "event":
        events.append(Event.from_json(msg.get("data"), "ws event"))
    return None  # an event, or a message type newer than this client


def _translate(exc: Exception, url: str) -> ClientError:
    if isinstance(exc, InvalidStatus) and exc.response.status_code in (401, 403):
        return UnauthorizedError(f"{url}: refused ({exc}); set MICROSTAGE_TOKEN", status_code=401)
    if isinstance(exc, ConnectionClosed) and exc.rcvd and exc.rcvd.code == _POLICY_VIOLATION:
        return UnauthorizedError(f"{url}: closed, token required; set MICROSTAGE_TOKEN")
    return DisconnectedError(f"{url}: stream lost ({exc!r})")


_FAILURES = (WebSocketException, OSError, TimeoutError)


class StateStream:
    """A blocking iterator of the console's states; opens on ``with`` or on first use."""

    def __init__(self, url: str, headers: Mapping[str, str], open_timeout_s: float = 10.0) -> None:
        self.url = url
        self.events: deque[Event] = deque(maxlen=EVENT_BACKLOG)
        self._headers = dict(headers)
        self._open_timeout_s = open_timeout_s
        self._ws: ClientConnection | None = None

    def __enter__(self) -> StateStream:
        self._connection()
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        if self._ws is not None:
            self._ws.close()
            self._ws = None

    def _connection(self) -> ClientConnection:
        if self._ws is None:
            try:
                self._ws = connect(
                    self.url, additional_headers=self._headers, open_timeout=self._open_timeout_s
                )
            except _FAILURES as exc:
                raise _translate(exc, self.url) from exc
        return self._ws

    def __iter__(self) -> Iterator[State]:
        return self

    def __next__(self) -> State:
        return self.recv()

    def recv(self, timeout_s: float | None = None) -> State:
        """The next state; ``TimeoutError`` when none comes within ``timeout_s``."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        ws = self._connection()
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                text = ws.recv(timeout=left)
            except TimeoutError:
                raise TimeoutError(f"{self.url}: no state within {timeout_s:g} s") from None
            except _FAILURES as exc:
                raise _translate(exc, self.url) from exc
            state = _state_or_event(text, self.events)
            if state is not None:
                return state

    def wait_for(self, predicate: Callable[[State], bool], timeout_s: float) -> State:
        """The first state for which ``predicate`` holds; ``TimeoutError`` past ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            state = self.recv(max(0.0, deadline - time.monotonic()))
            if predicate(state):
                return state


class AsyncStateStream:
    """An async iterator of the console's states: ``async with client.stream() as s``."""

    def __init__(self, url: str, headers: Mapping[str, str], open_timeout_s: float = 10.0) -> None:
        self.url = url
        self.events: deque[Event] = deque(maxlen=EVENT_BACKLOG)
        self._headers = dict(headers)
        self._open_timeout_s = open_timeout_s
        self._ws: AsyncConnection | None = None

    async def __aenter__(self) -> AsyncStateStream:
        await self._connection()
        return self

    async def __aexit__(self, *exc_info: Any) -> None:
        await self.close()

    async def close(self) -> None:
        if self._ws is not None:
            ws, self._ws = self._ws, None
            await ws.close()

    async def _connection(self) -> AsyncConnection:
        if self._ws is None:
            try:
                self._ws = await async_connect(
                    self.url, additional_headers=self._headers, open_timeout=self._open_timeout_s
                )
            except _FAILURES as exc:
                raise _translate(exc, self.url) from exc
        return self._ws

    def __aiter__(self) -> AsyncIterator[State]:
        return self

    async def __anext__(self) -> State:
        return await self.recv()

    async def recv(self) -> State:
        """The next state (wrap in ``asyncio.timeout`` for a deadline)."""
        ws = await self._connection()
        while True:
            try:
                text = await ws.recv()
            except _FAILURES as exc:
                raise _translate(exc, self.url) from exc
            state = _state_or_event(text, self.events)
            if state is not None:
                return state
