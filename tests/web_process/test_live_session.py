"""A real uvicorn on loopback, the loop thread on the wall clock: the scripted lab session."""

from __future__ import annotations

import importlib.util
import json
import sys
import threading
import time
from pathlib import Path
from types import ModuleType

import httpx
import pytest
from websockets.sync.client import connect

from server.client import Client
from server.common.errors import NotConnectedError
from server.common.settings import Settings
from server.common.store import Store
from server.in_process import create_app
from server.web_process.testing import serve_in_thread
from sim.types import Actuators

EXAMPLE = Path(__file__).parents[2] / "examples" / "move_and_wait.py"


def _example() -> ModuleType:
    spec = importlib.util.spec_from_file_location("move_and_wait", EXAMPLE)
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["move_and_wait"] = module
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_scripted_session_through_real_sockets(
    live_url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with Client(live_url) as stage, httpx.Client(base_url=live_url, timeout=30) as api:
        run = _example().session(stage)
        assert run.status == "completed"
        assert run.points_done == 6
        csv_text = api.get(f"/api/runs/{run.id}/csv").text
        assert len(csv_text.splitlines()) == 7
        state = api.get("/api/state").json()
        assert state["loop_stats"]["clock"] == "wall"
        assert state["loop_stats"]["ticks"] > 100
    out = capsys.readouterr().out
    assert "409" in out
    assert "PZT" in out  # the refusal names the actuator


@pytest.mark.slow
def test_websocket_stream_on_the_wall_clock(live_url: str) -> None:
    ws_url = live_url.replace("http", "ws") + "/ws"
    with connect(ws_url) as ws, httpx.Client(base_url=live_url) as api:
        t_first = json.loads(ws.recv(timeout=5))["data"]["t_s"]
        api.post("/api/move", json={"x_um": 1.0, "y_um": 0.5, "gamma_urad": -300.0})
        kinds: list[str] = []
        states = 0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < 1.0:
            msg = json.loads(ws.recv(timeout=5))
            if msg["type"] == "state":
                states += 1
                t_last = msg["data"]["t_s"]
            else:
                kinds.append(msg["data"]["kind"])
    assert "move" in kinds
    assert 15 <= states <= 40  # 30 Hz; fewer when the machine is busy
    assert t_last - t_first == pytest.approx(1.0, abs=0.3)  # simulated time keeps wall time


@pytest.mark.slow
def test_shutdown_halts_joins_and_closes(tmp_path: Path) -> None:
    app = create_app(Settings(data_dir=tmp_path, view3d=False, realtime=False))
    with serve_in_thread(app) as url:
        httpx.post(f"{url}/api/move", json={"x_um": 1.0, "y_um": 0.0, "gamma_urad": -300.0})
        assert app.state.stage_service.console.running
    assert not app.state.stage_service.console.running
    assert not any(t.name in ("control-loop", "event-writer") for t in threading.enumerate())
    with pytest.raises(RuntimeError, match="closed"):
        app.state.stage_service.store.events()
    with pytest.raises(NotConnectedError):  # the stage was closed after its last halt
        app.state.stage_service.console.stage.exchange(Actuators(0.0, 0.0, 0.0), 0.001)
    kinds = [e["kind"] for e in Store(tmp_path).events()]
    assert kinds[:2] == ["server_stop", "move"]
