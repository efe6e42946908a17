"""``microstage serve --epics-prefix``: the supervisor starts the IOC as a third process,
restarts it when it dies, and its moves reach the event log under its name."""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from caproto.threading.client import Context

from tests.console_fixtures import serve_console
from tests.epics.conftest import wait_until

pytestmark = pytest.mark.slow
PREFIX = "E2E:"


def children(pid: int) -> dict[int, str]:
    """The processes whose parent is ``pid``: their command lines."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            found[int(entry.name)] = cmd
    return found


def ioc_pid(serve_pid: int) -> int | None:
    return next((p for p, cmd in children(serve_pid).items() if "server.epics" in cmd), None)


@pytest.fixture
def served(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[str], str]]:
    with serve_console(tmp_path / "data", "--epics-prefix", PREFIX) as console:
        yield console.proc, console.url
    out = console.output()
    assert "EPICS IOC" in out  # the banner says where it serves
    assert "(loopback only)" in out


def _health(url: str) -> str | None:
    try:
        status: str = httpx.get(f"{url}/api/health", timeout=2).json()["status"]
    except httpx.TransportError:
        return None
    return status


def _read(name: str) -> float | None:
    context = Context()  # a fresh one: a restarted IOC is searched for again
    try:
        (channel,) = context.get_pvs(PREFIX + name, timeout=0.5)
        channel.wait_for_connection(timeout=1.0)
        return float(channel.read(timeout=1.0).data[0])
    except TimeoutError:
        return None
    finally:
        context.disconnect()


def test_the_ioc_is_a_supervised_client_of_the_stage_process(
    served: tuple[subprocess.Popen[str], str],
) -> None:
    proc, url = served
    wait_until("the IOC answering", lambda: _read("X.RBV") is not None, 30)
    context = Context()
    try:
        (gamma,) = context.get_pvs(f"{PREFIX}GAMMA", timeout=5.0)
        gamma.wait_for_connection(timeout=5.0)
        gamma.write([-300.0], wait=True, timeout=10.0)
    finally:
        context.disconnect()
    events = httpx.get(f"{url}/api/events").json()
    assert any(e["kind"] == "move" and e["source"] == f"epics:{PREFIX}" for e in events)
    first = ioc_pid(proc.pid)
    assert first is not None
    os.kill(first, signal.SIGKILL)
    wait_until("a new IOC process", lambda: ioc_pid(proc.pid) not in (None, first), 15)
    wait_until("the new IOC answering", lambda: _read("GAMMA") is not None, 30)
    assert _read("GAMMA") == pytest.approx(-300.0)  # it found the stage as it was
