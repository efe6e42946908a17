"""A websocket client that stops reading is dropped behind; the others and the loop go on.

This is the real thing, not the queue logic alone: a raw TCP client with a tiny receive
buffer completes the handshake and then never reads, so the server's socket buffers fill,
its sends block, and the stream must close that client (code 1013) on its send timeout
while a second, healthy client keeps getting states at the configured rate.
"""

from __future__ import annotations

import base64
import itertools
import os
import socket
import threading
import time
from pathlib import Path

import pytest
from websockets.sync.client import connect

from server.common.settings import Settings
from server.in_process import create_app
from server.web_process.testing import serve_in_thread


def _stalled_client(host: str, port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)  # before connect: a small window
    sock.connect((host, port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        (
            f"GET /ws HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        head += sock.recv(1)  # the handshake only; after it, nothing is ever read
    assert head.startswith(b"HTTP/1.1 101"), head
    return sock


@pytest.mark.slow  # ~10 s: the kernel's socket buffers must fill before a send blocks
def test_a_stalled_client_is_dropped_and_never_slows_the_others(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(
        "server.web_process.api.ws._SEND_TIMEOUT_S", 2.0
    )  # the mechanism, not its 10 s
    # The fastest stream the settings allow fills the stalled client's buffers soonest.
    app = create_app(Settings(data_dir=tmp_path, view3d=False, realtime=False, ws_hz=200))
    with serve_in_thread(app) as url:
        host, port = url.removeprefix("http://").split(":")
        broadcaster = app.state.broadcaster
        healthy_times: list[float] = []
        stop = threading.Event()

        def read_healthy() -> None:
            with connect(f"ws://{host}:{port}/ws") as ws:
                while not stop.is_set():
                    ws.recv(timeout=5)
                    healthy_times.append(time.monotonic())

        reader = threading.Thread(target=read_healthy, daemon=True)
        reader.start()
        stalled = _stalled_client(host, int(port))
        try:
            t0 = time.monotonic()
            while time.monotonic() - t0 < 2 and len(broadcaster.clients) < 2:
                time.sleep(0.05)
            assert len(broadcaster.clients) == 2
            ticks0 = app.state.stage_service.console.snapshot().tick
            deadline = t0 + 60
            while len(broadcaster.clients) > 1 and time.monotonic() < deadline:
                time.sleep(0.1)
            dropped_after_s = time.monotonic() - t0
            ticks = app.state.stage_service.console.snapshot().tick - ticks0
        finally:
            stop.set()
            reader.join(timeout=10)
            stalled.close()
    print(f"dropped after {dropped_after_s:.1f} s, ticks {ticks}, healthy {len(healthy_times)}")
    assert len(broadcaster.clients) <= 1, "the stalled client was never dropped"
    # The loop kept its 1 kHz pace meanwhile (a fifth allowed for a loaded machine).
    assert ticks > 0.8 * 1000 * dropped_after_s
    # The healthy client kept receiving at the stream rate the whole time: no gap of a second.
    gaps = [b - a for a, b in itertools.pairwise(healthy_times)]
    assert len(healthy_times) > 100 * dropped_after_s  # half the 200 Hz stream at least
    assert max(gaps) < 1.0
