"""A real uvicorn on loopback in a background thread, for tests, benchmarks and examples.

Tests of the API through real sockets (and the browser tests) need the whole stack:
uvicorn, the lifespan, the loop thread on the wall clock. ``serve_in_thread`` starts it on
a free port and stops it cleanly (the lifespan's shutdown runs) when the block exits.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import httpx
from fastapi import FastAPI

from server.web_process.http_server import console_server


def start_console(
    *flags: str, stderr: int | None = None, timeout_s: float = 90.0
) -> tuple[subprocess.Popen[bytes], str]:
    """``microstage serve --no-3d`` with ``flags`` as its own processes on a free port and a
    fresh data directory, once its health is ok: (the supervisor's process, its URL). For
    benchmarks: the caller stops it; its output goes nowhere (``stderr`` as given)."""
    port = free_port()
    data = tempfile.mkdtemp(prefix="microstage-bench-")
    cmd = [sys.executable, "-m", "server.cli", "serve", "--no-3d", "--port", str(port)]
    proc = subprocess.Popen(
        [*cmd, "--data-dir", data, *flags], stdout=subprocess.DEVNULL, stderr=stderr
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{url}/api/health", timeout=1).json()["status"] == "ok":
                return proc, url
        except (httpx.TransportError, ValueError, KeyError):
            pass
        time.sleep(0.1)
    proc.kill()
    raise SystemExit("the console did not come up")


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        port: int = s.getsockname()[1]
        return port


@contextmanager
def serve_in_thread(
    app: FastAPI,
    host: str = "127.0.0.1",
    port: int | None = None,
    timeout_s: float = 20.0,
    max_connections: int | None = None,
) -> Iterator[str]:
    """Run ``app`` under uvicorn in a thread; yields its base URL, e.g. ``http://127.0.0.1:PORT``."""
    port = free_port(host) if port is None else port
    server = console_server(app, host, port, log_level="warning", max_connections=max_connections)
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
