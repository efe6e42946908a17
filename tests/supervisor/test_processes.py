"""The two processes of ``microstage serve``, killed with -9 one at a time: what survives."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.console_fixtures import serve_console

pytestmark = pytest.mark.slow
POSE = {"x_um": 2.0, "y_um": -1.0, "gamma_urad": -350.0}


def wait_for(what: str, probe: Callable[[], Any], timeout_s: float) -> Any:
    """Poll ``probe`` until it returns something truthy; fail naming ``what`` after the deadline."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            value = probe()
        except httpx.TransportError:
            value = None
        if value:
            return value
        assert time.monotonic() < deadline, f"{what} within {timeout_s} s"
        time.sleep(0.02)


def health(url: str) -> dict[str, Any]:
    body: dict[str, Any] = httpx.get(f"{url}/api/health", timeout=2).json()
    return body


@pytest.fixture
def served(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[str], str]]:
    with serve_console(tmp_path / "data") as console:
        yield console.proc, console.url


def test_health_names_both_processes(served: tuple[subprocess.Popen[str], str]) -> None:
    proc, url = served
    body = health(url)
    stage, web = body["processes"]["stage"], body["processes"]["web"]
    assert {stage["pid"], web["pid"], proc.pid} == {stage["pid"], web["pid"], proc.pid}
    assert len({stage["pid"], web["pid"], proc.pid}) == 3  # three processes, not one
    assert stage["uptime_s"] > 0
    assert stage["ticks"] > 0
    state = httpx.get(f"{url}/api/state").json()
    stats = state["loop_stats"]
    assert set(stats) >= {"rate_hz", "ticks", "overruns", "lateness_p50_ms", "window"}
    assert stats["rate_hz"] == 1000.0


def test_kill_9_of_the_web_process_loses_nothing(served: tuple[subprocess.Popen[str], str]) -> None:
    _, url = served
    moved = httpx.post(f"{url}/api/move", json={**POSE, "wait": True}).json()
    before = health(url)["processes"]
    state_before = httpx.get(f"{url}/api/state").json()
    os.kill(before["web"]["pid"], signal.SIGKILL)
    t0 = time.monotonic()
    after = wait_for(
        "a new web process answering",
        lambda: (h := health(url))["processes"]["web"]["pid"] != before["web"]["pid"] and h,
        15,
    )
    restart_s = time.monotonic() - t0
    assert after["processes"]["stage"]["pid"] == before["stage"]["pid"]
    assert after["processes"]["stage"]["ticks"] > before["stage"]["ticks"]
    assert after["status"] == "ok"
    state = httpx.get(f"{url}/api/state").json()
    assert state["setpoint"] == state_before["setpoint"] == moved["setpoint"]
    for axis, tol in (("x_um", 0.05), ("y_um", 0.05), ("gamma_urad", 0.5)):
        assert state["true"][axis] == pytest.approx(state_before["true"][axis], abs=tol)
    print(f"web answered again {restart_s:.2f} s after kill -9")


def test_kill_9_of_the_stage_process_comes_back_halted_where_it_was(
    served: tuple[subprocess.Popen[str], str],
) -> None:
    _, url = served
    httpx.post(f"{url}/api/move", json={**POSE, "wait": True}).raise_for_status()
    time.sleep(0.1)  # the simulated device writes its memory every 50 ms
    before = httpx.get(f"{url}/api/state").json()
    stage_pid = health(url)["processes"]["stage"]["pid"]
    os.kill(stage_pid, signal.SIGKILL)
    t0 = time.monotonic()
    down = wait_for("health saying so", lambda: (h := health(url))["status"] != "ok" and h, 1.0)
    assert down["status"] == "disconnected"
    assert "stage process" in down["reason"]
    assert time.monotonic() - t0 <= 1.0
    refused = httpx.post(f"{url}/api/move", json=POSE)
    assert refused.status_code in (503, 409)
    back = wait_for(
        "the restarted stage process",
        lambda: (h := health(url))["processes"]["stage"] is not None and h,
        60,
    )
    assert back["processes"]["stage"]["pid"] != stage_pid
    assert back["status"] == "halted"
    state = httpx.get(f"{url}/api/state").json()
    for axis, tol in (("x_um", 1e-6), ("y_um", 1e-6), ("gamma_urad", 1e-5)):
        assert state["setpoint"][axis] == pytest.approx(before["setpoint"][axis], abs=tol)
    for a, b in zip(state["actuators"]["target_um"], before["actuators"]["target_um"], strict=True):
        assert a == pytest.approx(b, abs=1e-6)  # it holds what the device held: no jump
    assert httpx.post(f"{url}/api/move", json=POSE).status_code == 409  # halted until reset
    assert httpx.post(f"{url}/api/reset").status_code == 200
    assert httpx.post(f"{url}/api/move", json={**POSE, "wait": True}).status_code == 200


def test_oversized_and_invalid_bodies_are_refused_without_echo(
    served: tuple[subprocess.Popen[str], str],
) -> None:
    _, url = served
    junk = b"{" + b'"x_um": 1,' * 110_000 + b"}"
    t0 = time.monotonic()
    r = httpx.post(f"{url}/api/move", content=junk, headers={"content-type": "application/json"})
    assert r.status_code == 413
    assert len(r.content) < 200
    assert time.monotonic() - t0 < 2.0
    bad = {"x_um": "secret-input-" * 100, "y_um": [1] * 100, "gamma_urad": {"a": 1}}
    r = httpx.post(f"{url}/api/move", json=bad)
    assert r.status_code == 422
    assert "secret-input" not in r.text
    assert len(r.json()["detail"]) <= 5


def test_after_a_stage_restart_the_pages_still_get_every_event(
    served: tuple[subprocess.Popen[str], str],
) -> None:
    """The new stage process counts its events from 1 again; a page that was open all along,
    and one opened after, still see them (the web side numbers what it passes on), and the
    restart itself is in the event log with how the old process ended."""
    import json

    from websockets.sync.client import connect

    _, url = served
    ws_url = url.replace("http://", "ws://") + "/ws"
    with connect(ws_url, open_timeout=10) as before:
        for _ in range(3):  # a few events first, so the old process's count is ahead
            httpx.post(f"{url}/api/halt").raise_for_status()
            httpx.post(f"{url}/api/reset").raise_for_status()
        stage_pid = health(url)["processes"]["stage"]["pid"]
        os.kill(stage_pid, signal.SIGKILL)
        wait_for(
            "the restarted stage process",
            lambda: (
                (h := health(url))["processes"]["stage"] not in (None,)
                and h["processes"]["stage"]["pid"] != stage_pid
            ),
            60,
        )
        httpx.post(f"{url}/api/reset").raise_for_status()  # an event of the new process
        with connect(ws_url, open_timeout=10) as after:
            # The page open all along sees the restart and what follows; a new one what follows.
            for ws, wanted in ((before, {"stage_restarted", "reset"}), (after, {"reset"})):
                if ws is after:
                    httpx.post(f"{url}/api/halt").raise_for_status()
                    httpx.post(f"{url}/api/reset").raise_for_status()
                seen: set[str] = set()
                deadline = time.monotonic() + 10
                while not wanted <= seen:
                    message = json.loads(ws.recv(timeout=10))
                    if message["type"] == "event":
                        seen.add(message["data"]["kind"])
                    assert time.monotonic() < deadline, f"events seen: {seen}"
    logged = httpx.get(f"{url}/api/events", params={"limit": 50}).json()
    restarted = [e for e in logged if e["kind"] == "stage_restarted"]
    assert restarted, [e["kind"] for e in logged]
    assert "killed by SIGKILL" in restarted[0]["data"]["reason"]
