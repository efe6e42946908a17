"""A real uvicorn on loopback in a background thread, for tests, benchmarks and examples.

Tests of the API through real sockets (and the browser tests) need the whole stack:
uvicorn, the lifespan, the loop thread on the wall clock. ``serve_in_thread`` starts it on
a free port and stops it cleanly (the lifespan's shutdown runs) when the block exits.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

from fastapi import FastAPI

from server.web_server import console_server


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        port: int = s.getsockname()[1]
        return port


@contextmanager
def serve_in_thread(
    app: FastAPI, host: str = "127.0.0.1", port: int | None = None, timeout_s: float = 20.0
) -> Iterator[str]:
    """Run ``app`` under uvicorn in a thread; yields its base URL, e.g. ``http://127.0.0.1:PORT``."""
    port = free_port(host) if port is None else port
    server = console_server(app, host, port, log_level="warning")
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + timeout_s
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError(f"uvicorn did not start on {host}:{port}")
        time.sleep(0.01)
    try:
        yield f"http://{host}:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=timeout_s)
        if thread.is_alive():
            raise RuntimeError("uvicorn did not stop")
