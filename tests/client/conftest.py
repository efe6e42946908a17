"""Fixtures of the client tests: a real uvicorn on loopback, the loop on the wall clock."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from server.client import Client
from server.common.settings import Settings
from server.in_process import create_app
from server.web_process.testing import serve_in_thread

TOKEN = "client-tests-token-0123456789"


@pytest.fixture
def live_url(tmp_path: Path) -> Iterator[str]:
    app = create_app(Settings(data_dir=tmp_path, view3d=False, realtime=False))
    with serve_in_thread(app) as url:
        yield url


@pytest.fixture
def virtual_url(tmp_path: Path) -> Iterator[str]:
    """A console on the virtual clock: the loop steps only while a request waits, so a
    wait covers exactly its timeout of loop time however the machine schedules threads."""
    settings = Settings(data_dir=tmp_path, view3d=False, realtime=False, clock="virtual")
    with serve_in_thread(create_app(settings)) as url:
        yield url


@pytest.fixture
def token_url(tmp_path: Path) -> Iterator[str]:
    """A console that requires a token (as off loopback), still bound to loopback here."""
    settings = Settings(data_dir=tmp_path, view3d=False, realtime=False, token=TOKEN)  # type: ignore[arg-type]
    with serve_in_thread(create_app(settings)) as url:
        yield url


@pytest.fixture
def client(live_url: str, monkeypatch: pytest.MonkeyPatch) -> Iterator[Client]:
    monkeypatch.delenv("MICROSTAGE_TOKEN", raising=False)
    with Client(live_url, client_name="pytest-client") as c:
        yield c
