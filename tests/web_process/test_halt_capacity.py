"""HALT can never be locked out: half-open request heads, a crowd of websocket viewers or a
flood of slow requests fill what they may, and HALT still answers 200 within a second. And
what a connection may hold: a head of bounded size and time; a refused body's 413 reaches
its client however much it was sending."""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import requests
from websockets.sync.client import connect

from server.common.settings import Settings
from server.in_process import create_app
from server.web_process.security import admission
from server.web_process.testing import serve_in_thread

pytestmark = pytest.mark.slow
LIMIT = 40  # connections the server keeps open in these tests


@pytest.fixture
def url(tmp_path: Path) -> Iterator[str]:
    app = create_app(Settings(data_dir=tmp_path, view3d=False, realtime=False))
    with serve_in_thread(app, max_connections=LIMIT) as base:
        yield base


def _half_open(base: str, n: int) -> list[socket.socket]:
    host, port = base.removeprefix("http://").split(":")
    socks = []
    for _ in range(n):
        s = socket.create_connection((host, int(port)))
        s.sendall(b"GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")  # never ends
        socks.append(s)
    return socks


def _halt_within(base: str, limit_s: float = 1.0) -> float:
    t0 = time.monotonic()
    r = httpx.post(f"{base}/api/halt", timeout=limit_s)
    took = time.monotonic() - t0
    assert r.status_code == 200, r.text
    assert took <= limit_s
    return took


def test_half_open_heads_cannot_lock_out_halt(url: str) -> None:
    socks = _half_open(url, 3 * LIMIT)  # far past the connection limit
    try:
        _halt_within(url)
        assert httpx.get(f"{url}/api/state", timeout=2).json()["halted"]
        assert httpx.post(f"{url}/api/reset", timeout=2).status_code == 200
        assert httpx.get(f"{url}/api/ping", timeout=2).status_code == 200  # nor anything else
    finally:
        for s in socks:
            s.close()


def test_half_open_heads_without_the_token_cannot_either(tmp_path: Path) -> None:
    token = "a-token-of-twenty-chars"
    settings = Settings(data_dir=tmp_path, view3d=False, realtime=False, token=token)
    with serve_in_thread(create_app(settings), max_connections=LIMIT) as base:
        socks = _half_open(base, 3 * LIMIT)
        try:
            r = httpx.post(f"{base}/api/halt", headers={"Authorization": f"Bearer {token}"},
                           timeout=1.0)  # fmt: skip
            assert r.status_code == 200, r.text
        finally:
            for s in socks:
                s.close()


def test_a_crowd_of_viewers_cannot_lock_out_halt(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(admission, "MAX_WEBSOCKETS", LIMIT // 2)  # read when the app is built
    app = create_app(Settings(data_dir=tmp_path, view3d=False, realtime=False))
    with serve_in_thread(app, max_connections=LIMIT) as base:
        ws_url = base.replace("http://", "ws://") + "/ws"
        viewers, refused = [], 0
        try:
            for _ in range(LIMIT):  # more viewers than the server keeps connections
                try:
                    ws = connect(ws_url, open_timeout=5, close_timeout=0.1)
                    ws.recv(timeout=5)  # a refused one is closed (1013) before its first frame
                    viewers.append(ws)
                except Exception:
                    refused += 1
            assert refused >= LIMIT // 2
            _halt_within(base)
            assert httpx.get(f"{base}/api/ping", timeout=2).status_code == 200
        finally:
            for v in viewers:
                v.close()


def _slow_bodies(base: str, n: int) -> list[socket.socket]:
    """Requests whose bodies never finish: each holds its place among those under way."""
    host, port = base.removeprefix("http://").split(":")
    socks = []
    for _ in range(n):
        s = socket.create_connection((host, int(port)))
        s.sendall(b"POST /api/move HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                  b"Content-Type: application/json\r\nContent-Length: 60\r\n\r\n{")  # fmt: skip
        socks.append(s)
    return socks


def test_a_flood_of_slow_requests_cannot_lock_out_halt(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(admission, "MAX_REQUESTS", 8)
    app = create_app(Settings(data_dir=tmp_path, view3d=False, realtime=False))
    with serve_in_thread(app) as base:
        socks = _slow_bodies(base, 12)
        try:
            deadline = time.monotonic() + 5
            while (busy := httpx.get(f"{base}/api/state", timeout=2)).status_code != 503:
                assert time.monotonic() < deadline, "the slow requests never filled the cap"
                time.sleep(0.05)
            assert busy.headers["retry-after"] == "1"
            assert "requests under way" in busy.json()["detail"]
            _halt_within(base)
        finally:
            for s in socks:
                s.close()


def test_the_page_halts_over_the_websocket_it_has(url: str) -> None:
    with connect(url.replace("http://", "ws://") + "/ws", open_timeout=5) as ws:
        ws.send(json.dumps({"type": "halt"}))
        deadline = time.monotonic() + 2
        while True:
            message = json.loads(ws.recv(timeout=2))
            if message["type"] == "halt_ack":
                break
            assert time.monotonic() < deadline, "no halt_ack"
    assert httpx.get(f"{url}/api/state", timeout=2).json()["halted"]


def test_a_head_over_16_kb_is_refused_with_431(url: str) -> None:
    host, port = url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port))) as s:
        s.sendall(b"GET /api/ping HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Big: " + b"a" * 60_000 +
                  b"\r\n\r\n")  # fmt: skip
        s.settimeout(5)
        answer = s.recv(4096)
    assert answer.startswith(b"HTTP/1.1 431"), answer[:80]
    assert b"request head over 16384 bytes" in answer


@pytest.mark.parametrize("size", [1_000_000, 50_000_000])
def test_every_oversized_body_gets_its_413_with_httpx_and_requests(url: str, size: int) -> None:
    body = b"{" + b" " * (size - 2) + b"}"
    headers = {"content-type": "application/json"}
    r = httpx.post(f"{url}/api/move", content=body, headers=headers, timeout=30)
    assert r.status_code == 413
    assert r.json()["error"] == "PayloadTooLarge"
    q = requests.post(f"{url}/api/move", data=body, headers=headers, timeout=30)
    assert q.status_code == 413
    assert "request body over" in q.json()["detail"]
