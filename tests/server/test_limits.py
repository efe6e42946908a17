"""Limits on what comes in: body size before parsing, head time, terse 422s."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from server import limits
from server.app import create_app
from server.settings import Settings
from server.testing import serve_in_thread


def test_a_declared_oversized_body_gets_413_unread(client: TestClient) -> None:
    body = b"x" * (limits.MAX_BODY_BYTES + 1)
    r = client.post("/api/move", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 413
    assert r.json()["error"] == "PayloadTooLarge"


def test_a_streamed_oversized_body_is_cut_off_with_413(client: TestClient) -> None:
    def chunks() -> Iterator[bytes]:
        for _ in range(20):
            yield b" " * 8192

    r = client.post("/api/move", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413


def test_a_body_at_the_limit_is_parsed(client: TestClient) -> None:
    body = b'{"x_um": 0, "y_um": 0, "gamma_urad": -300}'
    body += b" " * (limits.MAX_BODY_BYTES - len(body))
    r = client.post("/api/check", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 200


def test_422_lists_a_few_reasons_and_never_the_input(client: TestClient) -> None:
    r = client.post("/api/move", json={f"k{i}": "leak-me" for i in range(50)})
    assert r.status_code == 422
    assert "leak-me" not in r.text
    assert 1 <= len(r.json()["detail"]) <= limits.MAX_ERRORS_SHOWN


@pytest.fixture
def live(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    monkeypatch.setattr(limits, "HEAD_TIMEOUT_S", 0.5)
    app = create_app(Settings(data_dir=tmp_path, view3d=False, realtime=False))
    with serve_in_thread(app) as url:
        yield url


def test_a_slow_request_head_is_closed_at_its_deadline(live: str) -> None:
    host, port = live.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=5) as sock:
        sock.sendall(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        t0 = time.monotonic()
        closed = False
        while time.monotonic() - t0 < 4:
            try:
                sock.sendall(b"X")  # one byte of a header at a time, never finishing the head
                sock.settimeout(0.2)
                if sock.recv(1024) == b"":
                    closed = True
                    break
            except TimeoutError:
                continue
            except OSError:
                closed = True
                break
        assert closed, "the server kept a never-ending request head open"
        assert time.monotonic() - t0 < 3
    assert httpx.get(f"{live}/api/health").status_code == 200  # others are served as before
