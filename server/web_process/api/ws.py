"""The websocket ``/ws``: state snapshots at a fixed rate, plus events, to any number of clients.

One broadcaster task encodes the latest snapshot once per period, as text and, on first
use, as one websocket frame that every client shares (a server's frames are unmasked, so
the bytes are the same for all). Under the console's own server (``server.web_process.
framed_ws``) the broadcaster writes that frame to each client's transport itself, in one
pass: no task wakeup, timeout or re-encoding per client. A client whose transport is over
its high-water mark is skipped: it holds only the newest state (an unsent older one is
dropped and counted) and a bounded queue of events, and its own sender task waits for the
transport to drain, then sends what is pending. So a slow client falls behind on its own
and never slows the others, the event loop or the control loop, and one that cannot take
a frame for ``_SEND_TIMEOUT_S`` is closed. Under another ASGI server (the test client) the
sender task sends every message through ``send_text``, from the same queue.
Messages are JSON text: ``{"type": "state", "data": <as GET /api/state>}`` and
``{"type": "event", "data": {"seq", "wall_s", "kind", "source", "data"}}``.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import logging
from collections import deque
from collections.abc import Sequence

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from server.common.errors import NotConnectedError
from server.common.events import Event, EventBus
from server.web_process import identity
from server.web_process.api.convert import StateEncoder
from server.web_process.framed_ws import FrameWriter, frame_writer, text_frame
from server.wire.port import StagePort

log = logging.getLogger(__name__)

router = APIRouter(tags=["stream"])

_EVENT_BACKLOG = 256
_SEND_TIMEOUT_S = 10.0  # a client that cannot take a frame for this long is closed


class Outgoing(str):
    """A message's text, with its websocket frame built on first use and then shared by
    every client it is offered to."""

    @functools.cached_property
    def frame(self) -> bytes:
        return text_frame(self)


def _frame(message: str) -> bytes:
    return message.frame if isinstance(message, Outgoing) else text_frame(message)


def _state_message(body: bytes) -> Outgoing:
    return Outgoing('{"type":"state","data":' + body.decode() + "}")


def _event_message(event: Event) -> Outgoing:
    return Outgoing(json.dumps({"type": "event", "data": event.as_dict()}, allow_nan=False))


class StreamClient:
    """One websocket's pending frames: the newest state and a bounded event backlog.

    With a ``writer`` (the console's server) what is offered goes out at once while the
    transport takes it; only what a full transport leaves waits for the sender task.
    """

    def __init__(self, ws: WebSocket, writer: FrameWriter | None = None) -> None:
        self.ws = ws
        self.writer = writer
        self.state: str | None = None
        self.events: deque[str] = deque(maxlen=_EVENT_BACKLOG)
        self.dropped_states = 0
        self.wake = asyncio.Event()
        self.last_word: tuple[str, int, str] | None = None
        self.finished = asyncio.Event()

    def offer(self, state: str, events: Sequence[str]) -> None:
        if self.last_word is not None:  # nothing goes out after the last word
            return
        if self.state is not None:
            self.dropped_states += 1
        self.state = state
        self.events.extend(events)
        self._write_or_wake()

    def reply(self, message: str) -> None:
        """A message for this client alone (an answer to what it sent), before any state."""
        if self.last_word is None:
            self.events.append(message)
            self._write_or_wake()

    def finish(self, message: str, code: int, reason: str) -> None:
        """Send ``message`` after the pending events, instead of any newer state, then close
        with ``code``; ``finished`` is set once that is done. The pump sends it, so it is
        the last frame whatever the broadcaster offers meanwhile."""
        self.last_word = (message, code, reason)
        self.state = None
        self.wake.set()

    def _write_or_wake(self) -> None:
        writer = self.writer
        if writer is not None and writer.can_write():
            self._write_pending(writer)
        else:
            self.wake.set()

    def _write_pending(self, writer: FrameWriter) -> None:
        """Events first, then the newest state; synchronous, so nothing comes between."""
        while self.events:
            writer.write(_frame(self.events.popleft()))
        state, self.state = self.state, None
        if state is not None:
            writer.write(_frame(state))

    async def pump(self) -> None:
        """Send what is pending whenever woken; events first, then the newest state."""
        try:
            if self.writer is not None:
                await self._pump_frames(self.writer)
            else:
                await self._pump_asgi()
        finally:
            self.finished.set()

    async def _pump_frames(self, writer: FrameWriter) -> None:
        while True:
            await self.wake.wait()
            self.wake.clear()
            # Woken behind a full transport: wait for it to drain, however many states the
            # broadcaster offers meanwhile (each replaces the last).
            async with asyncio.timeout(_SEND_TIMEOUT_S):
                await writer.writable()
            if not writer.open():
                return  # the peer left: the receiver ends the stream
            self._write_pending(writer)
            if self.last_word is not None:
                message, code, reason = self.last_word
                writer.write(_frame(message))
                await self.ws.close(code=code, reason=reason)
                return

    async def _pump_asgi(self) -> None:
        while True:
            await self.wake.wait()
            self.wake.clear()
            while self.events:
                async with asyncio.timeout(_SEND_TIMEOUT_S):
                    await self.ws.send_text(self.events.popleft())
            if self.last_word is not None:
                message, code, reason = self.last_word
                async with asyncio.timeout(_SEND_TIMEOUT_S):
                    await self.ws.send_text(message)
                await self.ws.close(code=code, reason=reason)
                return
            state, self.state = self.state, None
            if state is not None:
                async with asyncio.timeout(_SEND_TIMEOUT_S):
                    await self.ws.send_text(state)


class Broadcaster:
    """Encodes the snapshot once per period and offers it to every client."""

    def __init__(self, stage: StagePort, encoder: StateEncoder, hz: float) -> None:
        self._stage = stage
        self._bus: EventBus = stage.bus
        self._encoder = encoder
        self._period_s = 1.0 / hz
        self._seq = self._bus.last_seq
        self.clients: set[StreamClient] = set()
        self.last_word: tuple[str, int, str] | None = None  # once the console stops

    def stop_streams(self, message: str, code: int, reason: str) -> list[StreamClient]:
        """Every stream, and every one opened from now on (a page reconnecting while the
        console stops), gets ``message`` as its last frame and is closed with ``code``."""
        self.last_word = (message, code, reason)
        clients = list(self.clients)
        for client in clients:  # each client's own sender sends it, so nothing overtakes it
            client.finish(message, code, reason)
        return clients

    def current_state(self) -> Outgoing:
        """The state message, or a ``stage_down`` message saying why there is none."""
        try:
            return _state_message(self._encoder.encode(self._stage.snapshot()))
        except NotConnectedError as exc:
            return Outgoing(json.dumps({"type": "stage_down", "data": {"reason": str(exc)}}))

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
    client = StreamClient(websocket, frame_writer(websocket.scope))
    if broadcaster.last_word is not None:  # stopping: no state, so no moment of looking live
        client.finish(*broadcaster.last_word)
    else:
        client.offer(broadcaster.current_state(), [])
    broadcaster.clients.add(client)
    sender = asyncio.create_task(client.pump())
    receiver = asyncio.create_task(_receive(websocket, client))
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


async def _receive(websocket: WebSocket, client: StreamClient) -> None:
    """What a page sends: ``{"type": "halt"}`` halts the stage on the connection the page
    already has (no new one to be refused), answered with a ``halt_ack`` or a
    ``halt_refused`` event; anything else is read and ignored, and reading tells us when it
    leaves."""
    source = identity.source(websocket, websocket.app.state.settings.port)
    stage = websocket.app.state.stage
    with contextlib.suppress(WebSocketDisconnect):
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            if _is_halt(message.get("text")):
                client.reply(await _halt(stage, source))


def _is_halt(text: str | None) -> bool:
    if not text or len(text) > 256:
        return False
    try:
        doc = json.loads(text)
    except ValueError:
        return False
    return isinstance(doc, dict) and doc.get("type") == "halt"


async def _halt(stage: StagePort, source: str) -> str:
    try:
        await stage.halt(f"{source}#ws")
    except NotConnectedError as exc:
        return json.dumps({"type": "halt_refused", "data": {"reason": str(exc)}})
    return json.dumps({"type": "halt_ack", "data": {"source": source}})
