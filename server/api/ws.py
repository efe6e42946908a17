"""The websocket ``/ws``: state snapshots at a fixed rate, plus events, to any number of clients.

One broadcaster task encodes the latest snapshot once per period and offers it to every
client. A client holds only the newest state (an unsent older one is dropped and counted)
and a bounded queue of events, drained by its own sender task; so a slow client falls
behind on its own and never slows the others, the event loop or the control loop.
Messages are JSON text: ``{"type": "state", "data": <as GET /api/state>}`` and
``{"type": "event", "data": {"seq", "wall_s", "kind", "source", "data"}}``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections import deque

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from server.api.convert import StateEncoder
from server.events import Event, EventBus
from server.loop_api import LoopApi
from server.stages import NotConnectedError

log = logging.getLogger(__name__)

router = APIRouter(tags=["stream"])

_EVENT_BACKLOG = 256
_SEND_TIMEOUT_S = 10.0  # a client that cannot take a frame for this long is closed


def _state_message(body: bytes) -> str:
    return '{"type":"state","data":' + body.decode() + "}"


def _event_message(event: Event) -> str:
    return json.dumps({"type": "event", "data": event.as_dict()}, allow_nan=False)


class StreamClient:
    """One websocket's pending frames: the newest state and a bounded event backlog."""

    def __init__(self, ws: WebSocket) -> None:
        self.ws = ws
        self.state: str | None = None
        self.events: deque[str] = deque(maxlen=_EVENT_BACKLOG)
        self.dropped_states = 0
        self.wake = asyncio.Event()
        self.last_word: tuple[str, int, str] | None = None
        self.finished = asyncio.Event()

    def offer(self, state: str, events: list[str]) -> None:
        if self.last_word is not None:  # nothing goes out after the last word
            return
        if self.state is not None:
            self.dropped_states += 1
        self.state = state
        self.events.extend(events)
        self.wake.set()

    def finish(self, message: str, code: int, reason: str) -> None:
        """Send ``message`` after the pending events, instead of any newer state, then close
        with ``code``; ``finished`` is set once that is done. The pump sends it, so it is
        the last frame whatever the broadcaster offers meanwhile."""
        self.last_word = (message, code, reason)
        self.state = None
        self.wake.set()

    async def pump(self) -> None:
        """Send what is pending whenever woken; events first, then the newest state."""
        try:
            while True:
                await self.wake.wait()
                self.wake.clear()
                while self.events:
                    await asyncio.wait_for(
                        self.ws.send_text(self.events.popleft()), _SEND_TIMEOUT_S
                    )
                if self.last_word is not None:
                    message, code, reason = self.last_word
                    await asyncio.wait_for(self.ws.send_text(message), _SEND_TIMEOUT_S)
                    await self.ws.close(code=code, reason=reason)
                    return
                state, self.state = self.state, None
                if state is not None:
                    await asyncio.wait_for(self.ws.send_text(state), _SEND_TIMEOUT_S)
        finally:
            self.finished.set()


class Broadcaster:
    """Encodes the snapshot once per period and offers it to every client."""

    def __init__(self, loop: LoopApi, bus: EventBus, encoder: StateEncoder, hz: float) -> None:
        self._loop = loop
        self._bus = bus
        self._encoder = encoder
        self._period_s = 1.0 / hz
        self._seq = bus.last_seq
        self.clients: set[StreamClient] = set()

    def current_state(self) -> str:
        """The state message, or a ``stage_down`` message saying why there is none."""
        try:
            return _state_message(self._encoder.encode(self._loop.snapshot()))
        except NotConnectedError as exc:
            return json.dumps({"type": "stage_down", "data": {"reason": str(exc)}})

    def tick(self) -> None:
        events = self._bus.since(self._seq)
        if events:
            self._seq = events[-1].seq
        if not self.clients:
            return
        state = self.current_state()
        encoded = [_event_message(e) for e in events]
        for client in self.clients:
            client.offer(state, encoded)

    async def run(self) -> None:
        """Tick on fixed deadlines of the event loop's clock until cancelled."""
        clock = asyncio.get_running_loop()
        deadline = clock.time()
        while True:
            deadline += self._period_s
            await asyncio.sleep(max(0.0, deadline - clock.time()))
            if clock.time() - deadline > self._period_s:  # fell behind: do not burst
                deadline = clock.time()
            try:
                self.tick()
            except Exception:
                log.exception("websocket broadcast failed")


@router.websocket("/ws")
async def stream(websocket: WebSocket) -> None:
    """State snapshots at the configured rate, and events (moves, faults, run progress)."""
    broadcaster: Broadcaster = websocket.app.state.broadcaster
    await websocket.accept()
    client = StreamClient(websocket)
    client.offer(broadcaster.current_state(), [])
    broadcaster.clients.add(client)
    sender = asyncio.create_task(client.pump())
    receiver = asyncio.create_task(_drain_incoming(websocket))
    try:
        await asyncio.wait({sender, receiver}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        broadcaster.clients.discard(client)
        for task in (sender, receiver):
            task.cancel()
        for task in (sender, receiver):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
    if sender.done() and not sender.cancelled() and sender.exception() is not None:
        log.info("websocket client dropped: %r", sender.exception())
        with contextlib.suppress(Exception):
            await websocket.close(code=1013)


async def _drain_incoming(websocket: WebSocket) -> None:
    """Clients send nothing meaningful; reading tells us when they leave."""
    with contextlib.suppress(WebSocketDisconnect):
        while (await websocket.receive())["type"] != "websocket.disconnect":
            pass
