"""The websocket /ws: states at a fixed rate, events, many clients, slow ones fall behind."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketTestSession

from server.common.settings import Settings
from server.in_process import create_app
from server.stage_process.backends.sim import SimStage
from server.stage_process.console import StageConsole
from server.web_process.api.ws import StreamClient
from tests.stage_process.stage_doubles import Flaky


def _next(ws: WebSocketTestSession, kind: str, limit: int = 300) -> dict[str, Any]:
    for _ in range(limit):
        msg: dict[str, Any] = ws.receive_json()
        if msg["type"] == kind:
            return msg
    raise AssertionError(f"no {kind} message in {limit}")


def _event(ws: WebSocketTestSession, kind: str, limit: int = 300) -> dict[str, Any]:
    """The next event of this kind (others, such as server_start, may come first)."""
    for _ in range(limit):
        data: dict[str, Any] = _next(ws, "event")["data"]
        if data["kind"] == kind:
            return data
    raise AssertionError(f"no {kind} event in {limit}")


def test_states_arrive_at_the_configured_rate(tmp_path: Path) -> None:
    settings = Settings(clock="virtual", data_dir=tmp_path, view3d=False, ws_hz=50.0)
    with TestClient(create_app(settings)) as client, client.websocket_connect("/ws") as ws:
        first = ws.receive_json()
        assert first["type"] == "state"
        assert set(first["data"]) >= {"t_s", "loop", "setpoint", "measured", "actuators"}
        t0 = time.perf_counter()
        for _ in range(10):
            _next(ws, "state")
        rate = 10 / (time.perf_counter() - t0)
    assert 30.0 <= rate <= 60.0  # 50 Hz; fewer when the machine is busy, never a burst


def test_state_follows_the_loop(client: TestClient, loop: StageConsole) -> None:
    with client.websocket_connect("/ws") as ws:
        loop.advance(0.05)
        for _ in range(20):
            state = _next(ws, "state")["data"]
            if state["tick"] == 50:
                break
        assert state["t_s"] == pytest.approx(0.05)


def test_moves_and_faults_arrive_as_events(tmp_path: Path) -> None:
    stage = Flaky(SimStage())
    settings = Settings(clock="virtual", data_dir=tmp_path, view3d=False)
    with (
        TestClient(create_app(settings, stage=stage)) as client,
        client.websocket_connect("/ws") as ws,
    ):
        loop = client.app.state.stage_service.console  # type: ignore[attr-defined]
        move_id = client.post("/api/move", json={"x_um": 1, "y_um": 0, "gamma_urad": -300}).json()[
            "move_id"
        ]
        event = _event(ws, "move")
        assert event["data"]["move_id"] == move_id
        assert event["source"].startswith("script:")

        stage.fail_with = OSError("amplifier not answering")
        loop.step()
        event = _event(ws, "fault")
        assert "amplifier not answering" in event["data"]["message"]


def test_many_clients_each_get_the_stream(client: TestClient) -> None:
    sessions = [client.websocket_connect("/ws") for _ in range(5)]
    opened = [s.__enter__() for s in sessions]
    try:
        for ws in opened:
            assert _next(ws, "state")["type"] == "state"
        client.post("/api/halt")
        for ws in opened:
            assert _event(ws, "halt")["source"].startswith("script:")
    finally:
        for s in sessions:
            s.__exit__(None, None, None)


def test_a_slow_client_keeps_only_the_newest_state() -> None:
    async def scenario() -> StreamClient:
        client = StreamClient(ws=None)  # type: ignore[arg-type]  # never pumped: a stalled peer
        for i in range(5):
            client.offer(f"state {i}", [f"event {i}"] * 100)
        return client

    client = asyncio.run(scenario())
    assert client.state == "state 4"
    assert client.dropped_states == 4
    assert len(client.events) == 256  # bounded: the oldest events go first
    assert client.events[-1] == "event 4"


def test_a_stopping_console_says_bye_on_the_stream_before_closing(tmp_path: Path) -> None:
    """A real uvicorn stopping: every /ws client gets a ``bye`` message, then a 1001 close,
    while the server's other sockets are still open (the page acts on it before its 3D
    view's socket closes: server.web_process.http_server)."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    from server.web_process.testing import serve_in_thread

    cm = serve_in_thread(create_app(Settings(data_dir=tmp_path, view3d=False)))
    url = cm.__enter__()
    stopped = False
    try:
        with connect(url.replace("http://", "ws://") + "/ws", open_timeout=10) as ws:
            assert json.loads(ws.recv(timeout=10))["type"] in ("state", "event")
            stopper = threading.Thread(target=cm.__exit__, args=(None, None, None))
            stopper.start()
            stopped = True
            kinds, close_code = _read_until_closed(ws, ConnectionClosed)
            assert kinds[-1] == "bye"
            assert close_code == 1001
            stopper.join(timeout=20)
    finally:
        if not stopped:
            cm.__exit__(None, None, None)


def _read_until_closed(ws: Any, closed: type[Exception]) -> tuple[list[str], int | None]:
    """The message types a websocket got until its close, and the close code it got."""
    kinds: list[str] = []
    while True:
        try:
            kinds.append(json.loads(ws.recv(timeout=10))["type"])
        except closed as exc:
            rcvd = getattr(exc, "rcvd", None)
            return kinds, None if rcvd is None else int(rcvd.code)


def test_a_stream_opened_while_the_console_stops_gets_its_bye_and_no_state(
    client: TestClient,
) -> None:
    """A page reconnecting in the second between the bye and the listener's close must not
    see a state (it would look live again): it gets the bye, then the 1001 close."""
    from starlette.websockets import WebSocketDisconnect

    from server.web_process.http_server import BYE, GOING_AWAY

    with client.websocket_connect("/ws") as before:
        assert before.receive_json()["type"] == "state"
        broadcaster = client.app.state.broadcaster  # type: ignore[attr-defined]
        assert len(broadcaster.stop_streams(BYE, GOING_AWAY, "the console is stopping")) == 1
        while (msg := before.receive_json())["type"] != "bye":
            assert msg["type"] in ("state", "event"), msg
    with client.websocket_connect("/ws") as late:
        assert late.receive_json() == json.loads(BYE)
        with pytest.raises(WebSocketDisconnect) as closed:
            late.receive_json()
        assert closed.value.code == GOING_AWAY
