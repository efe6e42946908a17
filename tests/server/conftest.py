"""Fixtures of the server tests: the app on a virtual clock (TestClient) and on a real uvicorn."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.app import create_app
from server.loop import ControlLoop
from server.settings import Settings
from server.testing import serve_in_thread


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
def loop(client: TestClient) -> ControlLoop:
    lp: ControlLoop = client.app.state.loop  # type: ignore[attr-defined]
    return lp


@pytest.fixture
def live_url(tmp_path: Path) -> Iterator[str]:
    """A real uvicorn on a free loopback port, the loop thread on the wall clock."""
    app = create_app(Settings(data_dir=tmp_path, view3d=False, realtime=False))
    with serve_in_thread(app) as url:
        yield url


def wait_run_finished(client: TestClient, run_id: int, timeout_s: float = 120.0) -> dict[str, Any]:
    """Poll ``GET /api/runs/{id}`` until the run is no longer running; its last answer."""
    deadline = time.monotonic() + timeout_s
    while True:
        body: dict[str, Any] = client.get(f"/api/runs/{run_id}").json()
        if body["status"] != "running":
            return body
        assert time.monotonic() < deadline, body
        time.sleep(0.02)
