"""The web process of its own moves what exists after start-up out of the collector's
generations (``ConsoleServer(freeze_gc=True)``); servers inside the tests' process do not."""

from __future__ import annotations

import gc
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

from fastapi import FastAPI

from server.web_process.http_server import ConsoleServer, console_server
from server.web_process.testing import free_port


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


def _wait(condition: object, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():  # type: ignore[operator]
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def test_freeze_gc_freezes_once_started() -> None:
    gc.unfreeze()
    with _running(freeze_gc=True) as server:
        _wait(lambda: gc.get_freeze_count() > 0)
        assert server.started


def test_without_it_nothing_is_frozen() -> None:
    gc.unfreeze()
    with _running(freeze_gc=False) as server:
        _wait(lambda: server.started)
        assert gc.get_freeze_count() == 0
