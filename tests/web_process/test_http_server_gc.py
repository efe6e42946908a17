"""The web process of its own moves what exists after start-up out of the collector's
generations (``ConsoleServer(freeze_gc=True)``); servers inside the tests' process do not."""

from __future__ import annotations

import gc
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from fastapi import FastAPI

from server.web_process.http_server import ConsoleServer, console_server
from server.web_process.testing import free_port
from tests.gcs.fixtures import wait_until


@contextmanager
def _running(freeze_gc: bool) -> Iterator[ConsoleServer]:
    server = console_server(FastAPI(), "127.0.0.1", free_port(), "warning", freeze_gc=freeze_gc)
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    try:
        yield server
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        gc.unfreeze()


def test_freeze_gc_freezes_once_started() -> None:
    gc.unfreeze()
    with _running(freeze_gc=True) as server:
        wait_until(lambda: gc.get_freeze_count() > 0, 10.0, "the freeze after start-up")
        assert server.started


def test_without_it_nothing_is_frozen() -> None:
    gc.unfreeze()
    with _running(freeze_gc=False) as server:
        wait_until(lambda: server.started, 10.0, "the server's start")
        assert gc.get_freeze_count() == 0
