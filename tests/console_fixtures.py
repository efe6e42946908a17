"""Fixtures of the server tests: the app on a virtual clock (TestClient) and on a real uvicorn."""

from __future__ import annotations

import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.common.settings import Settings
from server.in_process import create_app
from server.stage_process.console import StageConsole
from server.stage_process.main import serve
from server.stage_process.service import StageService
from server.web_process.testing import free_port, serve_in_thread


def virtual_settings(data_dir: Path, **overrides: object) -> Settings:
    """The simulated stage on a virtual clock: nothing moves unless a test (or a wait) steps."""
    return Settings(clock="virtual", data_dir=data_dir, view3d=False, **overrides)  # type: ignore[arg-type]


@pytest.fixture
def app(tmp_path: Path) -> FastAPI:
    return create_app(virtual_settings(tmp_path))


@pytest.fixture
def client(app: FastAPI) -> Iterator[TestClient]:
    with TestClient(app) as c:
        yield c


@pytest.fixture
def loop(client: TestClient) -> StageConsole:
    lp: StageConsole = client.app.state.stage_service.console  # type: ignore[attr-defined]
    return lp


@pytest.fixture
def live_url(tmp_path: Path) -> Iterator[str]:
    """A real uvicorn on a free loopback port, the loop thread on the wall clock."""
    app = create_app(Settings(data_dir=tmp_path, view3d=False, realtime=False))
    with serve_in_thread(app) as url:
        yield url


def wait_run_finished(client: TestClient, run_id: int, timeout_s: float = 120.0) -> dict[str, Any]:
    """Poll ``GET /api/runs/{id}`` until the run is no longer running; its last answer."""
    return wait_finished(client, f"/api/runs/{run_id}", timeout_s)


def wait_finished(client: TestClient, path: str, timeout_s: float = 120.0) -> dict[str, Any]:
    """Poll ``GET path`` (a run, a scan) until its status is no longer running; its last answer."""
    deadline = time.monotonic() + timeout_s
    while True:
        body: dict[str, Any] = client.get(path).json()
        if body["status"] != "running":
            return body
        assert time.monotonic() < deadline, body
        time.sleep(0.02)


@contextmanager
def stage_behind_sockets(data_dir: Path, prefix: str) -> Iterator[tuple[StageService, Path]]:
    """The stage service on the wall clock behind its real Unix sockets (in a fresh short
    directory named ``prefix``: a socket path is limited); (service, socket directory)."""
    ipc_dir = Path(tempfile.mkdtemp(prefix=prefix))
    service = StageService(Settings(data_dir=data_dir, realtime=False))
    service.start()
    server = serve(service, ipc_dir)
    try:
        yield service, ipc_dir
    finally:
        server.close()
        service.stop()


@dataclass
class Served:
    """A real ``microstage serve`` (the supervisor and its processes) on a free port."""

    proc: subprocess.Popen[str]
    url: str
    log: Path

    def output(self) -> str:
        """What the console has printed so far (its banner, the processes' logs)."""
        return self.log.read_text(errors="replace")


@contextmanager
def serve_console(
    data_dir: Path, *flags: str, up: tuple[str, ...] = ("ok",), timeout_s: float = 60.0
) -> Iterator[Served]:
    """``microstage serve --no-3d`` with ``flags``, until its health is one of ``up``; it is
    stopped with SIGTERM (killed after 20 s) when the block ends. Its output goes to a file
    (a pipe nobody reads would fill and block the console's logging)."""
    port = free_port()
    log = data_dir.parent / f"{data_dir.name}-serve-{port}.log"
    with log.open("w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "serve", "--port", str(port), "--no-3d",
             "--data-dir", str(data_dir), *flags],
            stdout=out, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
    served = Served(proc, f"http://127.0.0.1:{port}", log)
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                if httpx.get(f"{served.url}/api/health", timeout=2).json()["status"] in up:
                    break
            except (httpx.TransportError, ValueError, KeyError):
                pass
            assert proc.poll() is None, served.output()[-3000:]
            assert time.monotonic() < deadline, (
                f"the console did not come up: {served.output()[-3000:]}"
            )
            time.sleep(0.05)
        yield served
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
