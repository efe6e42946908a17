"""Shared helpers of the GCS tests: an emulator on a free loopback port, raw sockets."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from server.emulator import EmulatedController, EmulatorServer, Faults
from server.gcs import Connection, Controller


@contextmanager
def running_emulator(
    faults: Faults | None = None, port: int = 0, seed: int = 0, **device_kw: object
) -> Iterator[EmulatorServer]:
    server = EmulatorServer(EmulatedController(seed=seed, faults=faults, **device_kw), port=port)  # type: ignore[arg-type]
    server.start()
    try:
        yield server
    finally:
        server.stop()


@contextmanager
def client_of(server: EmulatorServer, timeout_s: float = 1.0) -> Iterator[Controller]:
    link = Connection("127.0.0.1", server.port, timeout_s)
    link.connect()
    try:
        yield Controller(link)
    finally:
        link.close()


def raw_socket(server: EmulatorServer) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=2.0)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def read_until(sock: socket.socket, end: bytes, timeout_s: float = 2.0) -> bytes:
    """Bytes up to and including the first line that ends in ``end`` (not space + LF)."""
    sock.settimeout(timeout_s)
    data = b""
    while True:
        chunk = sock.recv(4096)
        if not chunk:
            raise ConnectionError(f"closed after {data!r}")
        data += chunk
        if data.endswith(end) and not data.endswith(b" " + end):
            return data


def wait_until(condition: Callable[[], bool], timeout_s: float = 5.0, what: str = "") -> float:
    """Poll ``condition`` until true; the time it took. Fails the test after ``timeout_s``."""
    t0 = time.monotonic()
    while not condition():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what or condition}")
        time.sleep(0.005)
    return time.monotonic() - t0
