"""The broadcast's own rules, without a network: one encode and one frame per period whatever
the number of clients, written to every client in the broadcaster's pass; a client whose
transport is full keeps only the newest state and never holds up the others; frames are
what a websocket peer parses back to the same text."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Generator
from pathlib import Path
from typing import Any

import pytest
from websockets.frames import Frame, Opcode
from websockets.streams import StreamReader
from websockets.sync.client import connect

from server.common.events import EventBus
from server.common.settings import Settings
from server.common.snapshot import StateSnapshot
from server.in_process import create_app
from server.web_process.api import ws
from server.web_process.api.convert import StateEncoder
from server.web_process.api.ws import Broadcaster, StreamClient
from server.web_process.framed_ws import text_frame
from server.web_process.testing import serve_in_thread


class CountingEncoder(StateEncoder):
    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def encode(self, snap: StateSnapshot) -> bytes:
        self.calls += 1
        return b'{"tick":%d}' % self.calls


class FakeStage:
    """What the broadcaster reads of the stage port: the event bus and the snapshot."""

    def __init__(self) -> None:
        self.bus = EventBus(store=None)

    def snapshot(self) -> Any:
        return object()  # the counting encoder never looks inside


class FakeWriter:
    """A ``FrameWriter`` over a transport that takes frames while ``room`` is set."""

    def __init__(self, room: bool = True) -> None:
        self.frames: list[bytes] = []
        self.room = asyncio.Event()
        if room:
            self.room.set()

    def open(self) -> bool:
        return True

    def can_write(self) -> bool:
        return self.room.is_set()

    async def writable(self) -> None:
        await self.room.wait()

    def write(self, frame: bytes) -> bool:
        self.frames.append(frame)
        return True


def _client(writer: FakeWriter) -> StreamClient:
    return StreamClient(ws=None, writer=writer)  # type: ignore[arg-type]  # frames only


def _text(frame: bytes) -> str:
    reader = StreamReader()
    reader.feed_data(frame)
    parser: Generator[None, None, Frame] = Frame.parse(reader.read_exact, mask=False)
    try:
        next(parser)
    except StopIteration as done:
        parsed: Frame = done.value
    else:
        raise AssertionError("the frame is incomplete")
    assert parsed.opcode is Opcode.TEXT
    assert parsed.fin
    assert not parsed.rsv1
    return bytes(parsed.data).decode()


def test_one_encode_and_one_frame_per_tick_for_fifty_clients() -> None:
    async def scenario() -> tuple[CountingEncoder, list[FakeWriter]]:
        encoder = CountingEncoder()
        broadcaster = Broadcaster(FakeStage(), encoder, hz=30.0)  # type: ignore[arg-type]
        writers = [FakeWriter() for _ in range(50)]
        broadcaster.clients.update(_client(w) for w in writers)
        for _ in range(3):
            broadcaster.tick()  # written in the pass itself: no task runs between ticks
        return encoder, writers

    encoder, writers = asyncio.run(scenario())
    assert encoder.calls == 3
    for tick in range(3):
        frames = {id(w.frames[tick]) for w in writers}
        assert len(frames) == 1, "every client gets the very same frame object"
    assert _text(writers[0].frames[2]) == '{"type":"state","data":{"tick":3}}'


def test_a_full_client_keeps_the_newest_state_and_never_delays_a_fast_one() -> None:
    async def scenario() -> tuple[FakeWriter, FakeWriter]:
        stage = FakeStage()
        broadcaster = Broadcaster(stage, CountingEncoder(), hz=30.0)  # type: ignore[arg-type]
        fast, slow = FakeWriter(), FakeWriter(room=False)
        slow_client = _client(slow)
        broadcaster.clients.update({_client(fast), slow_client})
        pump = asyncio.create_task(slow_client.pump())
        for i in range(3):
            stage.bus.publish("move", "test", move_id=i)
            broadcaster.tick()
            assert len(fast.frames) == 2 * (i + 1)  # its event and its state, at once
        assert slow.frames == []
        assert slow_client.dropped_states == 2
        slow.room.set()  # the slow peer reads again: its sender sends what is pending
        async with asyncio.timeout(5):
            while len(slow.frames) < 4:
                await asyncio.sleep(0.01)
        pump.cancel()
        return fast, slow

    fast, slow = asyncio.run(scenario())
    texts = [_text(f) for f in slow.frames]
    assert [json.loads(t)["type"] for t in texts] == ["event", "event", "event", "state"]
    assert texts[-1] == '{"type":"state","data":{"tick":3}}'  # the newest only
    assert [_text(f) for f in fast.frames[-2:]] == texts[-2:]


def test_a_client_that_takes_no_frame_within_the_timeout_is_dropped(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(ws, "_SEND_TIMEOUT_S", 0.2)

    async def scenario() -> BaseException | None:
        client = _client(FakeWriter(room=False))
        client.offer(ws.Outgoing("state"), [])
        pump = asyncio.create_task(client.pump())
        async with asyncio.timeout(5):
            await client.finished.wait()
        return pump.exception()

    assert isinstance(asyncio.run(scenario()), TimeoutError)


@pytest.mark.parametrize("size", [10, 200, 70_000])  # the three lengths of a frame's header
def test_a_frame_is_the_text_a_peer_reads(size: int) -> None:
    text = '{"type":"state","data":"' + "µ" * size + '"}'
    assert _text(text_frame(text)) == text


def test_the_console_server_streams_through_the_shared_frames(tmp_path: Path) -> None:
    app = create_app(Settings(data_dir=tmp_path, view3d=False, realtime=False))
    with serve_in_thread(app) as url, connect(url.replace("http", "ws", 1) + "/ws") as peer:
        kinds = {json.loads(peer.recv(timeout=5))["type"] for _ in range(5)}
        (client,) = app.state.broadcaster.clients
        assert client.writer is not None  # the frames did not go through send_text
        peer.send(json.dumps({"type": "halt"}))
        for _ in range(100):  # the answer comes through the same writer, among the states
            message = json.loads(peer.recv(timeout=5))
            if message["type"] == "halt_ack":
                break
        else:
            raise AssertionError("no halt_ack")
    assert kinds <= {"state", "event"}
    assert "state" in kinds
