"""Fixtures of the IOC's tests: a stage service on real Unix sockets, the IOC on its own event
loop in a thread, and a Channel Access client, all on loopback ports of their own.

Channel Access uses UDP 5064/5065 unless told otherwise; these tests take free ports once
for the session (libca, under ophyd-async, reads them once per process) and send nothing
beyond 127.0.0.1: clients search 127.0.0.1 only, the IOC's beacons stay on loopback.
"""

from __future__ import annotations

import asyncio
import os
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from server.common.settings import Settings
from server.epics.ioc import StageIoc
from server.epics.main import LOOPBACK_BEACONS
from server.epics.main import serve as serve_ioc
from server.stage_process.service import StageService
from sim.types import Pose
from tests.console_fixtures import stage_behind_sockets

PREFIX = "TST:"
START = Pose(3.0, 1.0, -380.0)  # inside the workspace, every axis free to move both ways
TEST = "tester"


def _free_udp_tcp_port() -> int:
    """A port free for both UDP and TCP on loopback (CA searches on UDP, serves on TCP)."""
    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as t:
            t.bind(("127.0.0.1", 0))
            port: int = t.getsockname()[1]
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
                try:
                    u.bind(("127.0.0.1", port))
                except OSError:
                    continue
            return port
    raise RuntimeError("no free port for Channel Access")


def ca_environment() -> dict[str, str]:
    """Loopback-only Channel Access on ports of its own, for servers and clients alike."""
    server, beacon = _free_udp_tcp_port(), _free_udp_tcp_port()
    return {
        "EPICS_CA_SERVER_PORT": str(server),
        "EPICS_CA_REPEATER_PORT": str(beacon),
        "EPICS_CAS_BEACON_PORT": str(beacon),
        "EPICS_CA_AUTO_ADDR_LIST": "NO",
        "EPICS_CA_ADDR_LIST": "127.0.0.1",
        "EPICS_CAS_INTF_ADDR_LIST": "127.0.0.1",
        "EPICS_CAS_AUTO_BEACON_ADDR_LIST": "NO",
        "EPICS_CAS_BEACON_ADDR_LIST": LOOPBACK_BEACONS,
    }


@pytest.fixture(scope="session", autouse=True)
def ca_env() -> Iterator[dict[str, str]]:
    env = ca_environment()
    before = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    yield env
    for k, v in before.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture(scope="module")
def stage(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[StageService, Path]]:
    """The stage service on the wall clock behind its real Unix sockets."""
    with stage_behind_sockets(tmp_path_factory.mktemp("data"), "epics-") as stage:
        yield stage


@contextmanager
def ioc_in_thread(ipc_dir: Path, prefix: str = PREFIX, hz: float = 10.0) -> Iterator[StageIoc]:
    """The IOC process's ``serve`` on an event loop of its own, in a thread."""
    settings = Settings(ipc_dir=ipc_dir, epics_prefix=prefix, epics_hz=hz)
    ready = threading.Event()
    box: dict[str, Any] = {}

    def started(ioc: StageIoc) -> None:
        box["ioc"] = ioc
        ready.set()

    async def main() -> None:
        box["loop"], box["stop"] = asyncio.get_running_loop(), asyncio.Event()
        await serve_ioc(settings, box["stop"], started)

    def run() -> None:
        try:
            asyncio.run(main())
        except BaseException as exc:  # shown by the fixture, not lost in the thread
            box["error"] = exc
            ready.set()

    thread = threading.Thread(target=run, name="ioc", daemon=True)
    thread.start()
    assert ready.wait(30.0), "the IOC did not start"
    if "error" in box:
        raise box["error"]
    try:
        yield box["ioc"]
    finally:
        box["loop"].call_soon_threadsafe(box["stop"].set)
        thread.join(10.0)
        assert not thread.is_alive(), "the IOC thread did not stop"
        assert "error" not in box, box.get("error")


@pytest.fixture(scope="module")
def ioc(stage: tuple[StageService, Path]) -> Iterator[StageIoc]:
    with ioc_in_thread(stage[1]) as running:
        yield running


def wait_until(what: str, probe: Callable[[], Any], timeout_s: float = 10.0) -> Any:
    """Poll ``probe`` until it returns something truthy; fail naming ``what``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = probe()
        if value:
            return value
        assert time.monotonic() < deadline, f"{what} within {timeout_s} s"
        time.sleep(0.01)


@pytest.fixture
def at_start(stage: tuple[StageService, Path], ioc: StageIoc) -> StageService:
    """The stage reset, at START in closed loop, nobody in control, the IOC following it."""
    console = stage[0].console
    console.claim_control(TEST, force=True)
    console.reset(TEST)
    console.set_mode("closed", TEST)
    console.wait_on_target(console.request_move(START, TEST), 5.0)
    console.release_control(TEST)
    wait_until("the IOC posting the start pose", lambda: all(
        float(pv.value) == v for pv, v in zip(ioc.pvs.commanded, START, strict=True)))  # fmt: skip
    return stage[0]
