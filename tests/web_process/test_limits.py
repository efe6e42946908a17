"""Limits on what comes in: body size before parsing, head time, terse 422s."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from server.common.settings import Settings
from server.in_process import create_app
from server.web_process.security import connections, limits
from server.web_process.testing import serve_in_thread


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
    monkeypatch.setattr(connections, "HEAD_TIMEOUT_S", 0.5)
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


async def _oversized_bodies_under_load(url: str, seconds: float) -> list[tuple[str, float]]:
    """50 ``/ws`` readers and 100 REST requests/s while a 1 MB body is posted every 0.5 s
    (the third one 50 MB): each post's status, or the error that replaced it, and its time."""
    from websockets.asyncio.client import connect

    stop = asyncio.Event()
    frames = [0]

    async def reader() -> None:
        async with connect(url.replace("http", "ws", 1) + "/ws") as ws:
            while not stop.is_set():
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(ws.recv(decode=False), 0.5)
                    frames[0] += 1

    async def rest(c: httpx.AsyncClient) -> None:
        while not stop.is_set():
            await asyncio.gather(c.get("/api/state"), c.get("/api/ping"))
            await asyncio.sleep(0.02)

    posted: list[tuple[str, float]] = []
    async with httpx.AsyncClient(base_url=url, timeout=30) as c:
        load = [asyncio.create_task(reader()) for _ in range(50)]
        load.append(asyncio.create_task(rest(c)))
        for n in range(int(seconds / 0.5)):
            body = b"{" + b" " * ((50_000_000 if n == 2 else 1_000_000) - 2) + b"}"
            async with httpx.AsyncClient(base_url=url, timeout=30) as poster:
                t0 = time.perf_counter()
                try:
                    r = await poster.post(
                        "/api/move", content=body, headers={"content-type": "application/json"}
                    )
                    posted.append((str(r.status_code), time.perf_counter() - t0))
                except httpx.TransportError as exc:
                    posted.append((type(exc).__name__, time.perf_counter() - t0))
            await asyncio.sleep(0.5)
        stop.set()
        await asyncio.gather(*load)
    assert frames[0] > 0, "the stream did not run beside the posts"
    return posted


@pytest.mark.slow  # ~10 s: a stream and REST load must run while the bodies arrive
def test_every_oversized_body_gets_its_413_under_load(tmp_path: Path) -> None:
    app = create_app(Settings(data_dir=tmp_path, view3d=False, realtime=False))
    with serve_in_thread(app) as url:
        posted = asyncio.run(_oversized_bodies_under_load(url, seconds=5.0))
    print("413 times (ms):", [round(t * 1e3, 1) for _, t in posted])
    assert [status for status, _ in posted] == ["413"] * len(posted), posted
    # The bound that matters is "the 413, not a reset"; its time is the benchmark's figure
    # (bench/bench_broadcast.py --junk): here the server shares an interpreter with the load.
    assert max(t for _, t in posted) < 10.0
