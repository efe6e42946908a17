"""Every state-changing route, run against both layouts: the stage service in this process
(the in-process link) and the two real processes of ``microstage serve`` (the Unix
sockets). The same requests must get the same answers and have the same effects."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from server.common.settings import Settings
from server.in_process import create_app
from server.web_process.app import api_routes
from server.web_process.testing import serve_in_thread
from tests.console_fixtures import serve_console

pytestmark = pytest.mark.slow
POSE = {"x_um": 1.0, "y_um": -1.0, "gamma_urad": -300.0}
Check = Callable[[httpx.Response], None]


def _status(code: int) -> Check:
    def check(r: httpx.Response) -> None:
        assert r.status_code == code, r.text

    return check


def _wait_run(client: httpx.Client, run_id: int) -> None:
    deadline = time.monotonic() + 60
    while client.get(f"/api/runs/{run_id}").json()["status"] == "running":
        assert time.monotonic() < deadline, "the run did not end"
        time.sleep(0.05)


def _wait_scan(client: httpx.Client, scan_id: int) -> None:
    deadline = time.monotonic() + 60
    while client.get(f"/api/scans/{scan_id}").json()["status"] == "running":
        assert time.monotonic() < deadline, "the scan did not end"
        time.sleep(0.05)


def scenario(client: httpx.Client) -> list[tuple[str, str]]:
    """The requests, each checked; the (method, route path) pairs it exercised."""
    done: list[tuple[str, str]] = []

    def call(method: str, path: str, route: str, check: Check, **kw: Any) -> httpx.Response:
        r = client.request(method, path, **kw)
        check(r)
        done.append((method, route))
        return r

    call("POST", "/api/control/claim", "/api/control/claim", _status(200), json={"name": "alice"})
    call("POST", "/api/move", "/api/move", _status(200), json={**POSE, "wait": True})
    call("POST", "/api/jog", "/api/jog", _status(200), json={"axis": "x", "step": 0.5})
    call("PUT", "/api/loop", "/api/loop", _status(200), json={"mode": "closed"})
    call("PUT", "/api/controller", "/api/controller", _status(200), json={"tolerance_x_um": 0.03})
    call("POST", "/api/check", "/api/check", _status(200), json=POSE)
    call("POST", "/api/halt", "/api/halt", _status(200))
    refused = client.post("/api/move", json=POSE)
    assert refused.status_code == 409, refused.text  # halted until a reset
    off = call("PUT", "/api/servo", "/api/servo", _status(200), json={"pzt": [3], "on": False})
    assert off.json()["servo_on"] == [True, True, False]
    on = call("PUT", "/api/servo", "/api/servo", _status(200), json={"pzt": [3], "on": True})
    assert on.json()["servo_on"] == [True, True, True]
    call("POST", "/api/reset", "/api/reset", _status(200))
    eq5 = client.get("/api/calibration/versions/eq5").json()["model"]
    call("POST", "/api/calibration", "/api/calibration", _status(200), json={"model": eq5})
    call("POST", "/api/calibration/revert", "/api/calibration/revert", _status(200),
         json={"version": "eq5"})  # fmt: skip
    run = call("POST", "/api/runs", "/api/runs", _status(201), json={"n": 2, "loop": "open"})
    run_id = run.json()["id"]
    call("POST", f"/api/runs/{run_id}/cancel", "/api/runs/{run_id}/cancel", _status(200))
    _wait_run(client, run_id)
    raster = {"line_rate_hz": 10.0, "lines": 20, "points_per_line": 20}
    call("POST", "/api/scans", "/api/scans", _status(200), json={**raster, "verify_only": True})
    scan_id = call("POST", "/api/scans", "/api/scans", _status(201), json=raster).json()["id"]
    call("POST", f"/api/scans/{scan_id}/stop", "/api/scans/{scan_id}/stop", _status(200))
    _wait_scan(client, scan_id)
    assert client.get(f"/api/scans/{scan_id}").json()["status"] == "cancelled"
    call("PUT", "/api/view/nobody-has-this-key", "/api/view/{key}", _status(404),
         json={"hidden": True})  # fmt: skip
    call("PUT", "/api/positions/centre", "/api/positions/{name}", _status(200), json=POSE)
    saved = client.get("/api/positions").json()
    assert [(p["name"], p["x_um"]) for p in saved] == [("centre", POSE["x_um"])]
    call("DELETE", "/api/positions/centre", "/api/positions/{name}", _status(200))
    assert client.get("/api/positions").json() == []
    call("POST", "/api/control/release", "/api/control/release", _status(200))
    assert client.get("/api/control").json()["holder"] is None
    return done


@pytest.fixture(scope="module")
def in_process(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    data = Path(tmp_path_factory.mktemp("in-process"))
    app = create_app(Settings(data_dir=data, view3d=False, realtime=False))
    with serve_in_thread(app) as url:
        yield url


@pytest.fixture(scope="module")
def two_processes(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    with serve_console(Path(tmp_path_factory.mktemp("two-processes")) / "data") as console:
        yield console.url


@pytest.mark.parametrize("layout", ["in_process", "two_processes"])
def test_every_state_changing_route_on_each_layout(
    layout: str, request: pytest.FixtureRequest
) -> None:
    url: str = request.getfixturevalue(layout)
    with httpx.Client(base_url=url, timeout=30) as client:
        done = scenario(client)
        events = client.get("/api/events", params={"limit": 200}).json()
    kinds = {e["kind"] for e in events}
    assert {"move", "jog", "loop", "halt", "reset", "calibration", "control"} <= kinds
    app = create_app(Settings(view3d=False))  # only its routes are read: nothing starts
    changing = {
        (method, path)
        for path, methods in api_routes(app)
        for method in methods
        if method in {"POST", "PUT", "PATCH", "DELETE"}
    }
    assert len(changing) >= 10  # the check sees the routes (a lazy router hides them)
    assert changing <= set(done), f"not exercised: {sorted(changing - set(done))}"
