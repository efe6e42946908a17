"""One door to the 3D view: with the scene running, the console's process listens on one
TCP port (uvicorn's), viser only on a 0600 Unix socket, and the proxied view still works;
a page on another site cannot open the view's websocket."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import viser
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from server.common.settings import Settings
from server.in_process import create_app
from server.web_process.testing import serve_in_thread
from server.web_process.view3d import uds as viser_uds

SUBPROTOCOL = f"viser-v{viser.__version__}"
_LISTEN = "0A"  # TCP state LISTEN in /proc/net/tcp


def listening_tcp_ports() -> set[int]:
    """TCP ports this process has a listening socket on (Linux /proc)."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    ports = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not Path(table).exists():
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == _LISTEN and fields[9] in inodes:
                ports.add(int(fields[1].rsplit(":", 1)[1], 16))
    return ports


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, object]]:
    before = listening_tcp_ports()
    app = create_app(Settings(data_dir=tmp_path_factory.mktemp("door"), realtime=False))
    with serve_in_thread(app) as url:
        yield url, (app, before)


def test_nothing_but_the_console_port_listens_on_tcp(live: tuple[str, object]) -> None:
    url, (app, before) = live  # type: ignore[misc]
    port = int(url.rsplit(":", 1)[1])
    assert app.state.scene is not None  # the 3D view is running
    assert listening_tcp_ports() - before == {port}


def test_the_view_is_reached_only_through_the_proxy(live: tuple[str, object]) -> None:
    url, _ = live
    page = httpx.get(f"{url}/viser/", headers={"accept-encoding": "identity"})
    assert "<title>Viser</title>" in page.text
    ws_url = url.replace("http://", "ws://") + "/viser"
    with connect(ws_url, subprotocols=[SUBPROTOCOL], open_timeout=10) as ws:  # a script
        assert isinstance(ws.recv(timeout=10), bytes)
    with connect(
        ws_url,
        subprotocols=[SUBPROTOCOL],
        origin=url,
        open_timeout=10,  # type: ignore[arg-type]
    ) as ws:  # the console's own page
        assert isinstance(ws.recv(timeout=10), bytes)


@pytest.mark.parametrize("origin", ["http://evil.example", "http://127.0.0.1:1"])
def test_another_site_cannot_open_the_view_websocket(live: tuple[str, object], origin: str) -> None:
    url, _ = live
    ws_url = url.replace("http://", "ws://") + "/viser"
    with (
        pytest.raises(InvalidStatus) as info,
        connect(ws_url, subprotocols=[SUBPROTOCOL], origin=origin, open_timeout=10),  # type: ignore[arg-type]
    ):
        pass
    assert info.value.response.status_code == 403


def test_viser_knows_whose_browser_each_connection_is(live: tuple[str, object]) -> None:
    """The proxy names the operator to viser (a click's source) and logs the browser."""
    url, (app, _) = live  # type: ignore[misc]
    scene = app.state.scene
    ws_url = url.replace("http://", "ws://") + "/viser"
    cookie = {"Cookie": "microstage_operator_8000=alice"}
    with connect(
        ws_url, subprotocols=[SUBPROTOCOL], additional_headers=cookie, open_timeout=10
    ) as ws:
        assert isinstance(ws.recv(timeout=10), bytes)
        ids = list(scene._server._websock_server._live_connections)
        who = {viser_uds.client_identity(scene._server, i) for i in ids}
        assert "alice" in who
        local = ws.local_address
    opened = [e for e in app.state.stage_service.bus.since(0) if e.kind == "viser_open"]
    assert any(
        e.source == "alice#viser" and e.data["client"] == f"{local[0]}:{local[1]}" for e in opened
    )


def test_a_click_acts_for_its_operator_only(live: tuple[str, object]) -> None:
    url, (app, _) = live  # type: ignore[misc]
    scene = app.state.scene
    r = httpx.post(f"{url}/api/control/claim", json={"force": True}, headers={"X-Operator": "bob"})
    assert r.json()["holder"] == "bob"
    view = scene.add_view(scene.server, "test")
    refused = scene.click((0.5, 0.5), view, "alice#viser")
    assert refused.refused is not None
    assert "bob is in control" in refused.refused
    assert scene.click((0.5, 0.5), view, "bob#viser").refused is None
    httpx.post(f"{url}/api/control/release", headers={"X-Operator": "bob"})
