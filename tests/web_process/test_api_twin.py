"""``GET /api/twin`` and the twin in ``/api/health`` and ``/api/events``, on the simulated
stage (virtual clock): calibrating first, then monitoring; a probe gain injected into the
simulator shows as a ``twin_alarm`` event naming the probe, in the twin's active and
recent alarms and in health, until the twin re-arms."""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

from fastapi.testclient import TestClient

from server.stage_process.backends.sim import SimStage
from server.stage_process.service import StageService
from tests.twin_moves import Mover


def _service(client: TestClient) -> StageService:
    svc: StageService = client.app.state.stage_service  # type: ignore[attr-defined]
    return svc


def _twin_alarm_events(client: TestClient, timeout_s: float = 5.0) -> list[dict[str, Any]]:
    """The logged twin_alarm events, once the store's writer has them (bounded wait)."""
    deadline = time.monotonic() + timeout_s
    while True:
        body = client.get("/api/events", params={"limit": 1000}).json()
        found = [e for e in body if e["kind"] == "twin_alarm"]
        if found or time.monotonic() > deadline:
            return found
        time.sleep(0.02)


def test_twin_route_calibrates_then_reports_an_alarm_everywhere(client: TestClient) -> None:
    body = client.get("/api/twin").json()
    assert (body["enabled"], body["state"]) == (True, "calibrating")
    assert client.get("/api/health").json()["twin"] == {
        "enabled": True, "state": "calibrating", "active": []
    }  # fmt: skip
    service = _service(client)
    mover = Mover(service, seed=11)
    mover.calibrated()
    body = client.get("/api/twin").json()
    assert body["state"] == "monitoring"
    assert body["residual"]["probe_um"][0] is not None
    assert len(body["history"]["t_s"]) > 10
    since = body["history"]["t_s"][-1]
    assert client.get("/api/twin", params={"since_s": since}).json()["history"]["t_s"] == []
    assert _twin_alarm_events(client, timeout_s=0.2) == []

    stage = service.console.stage
    assert isinstance(stage, SimStage)
    stage.probe_errors = replace(stage.probe_errors, scale_error=(0.0, 0.0, 0.02))
    mover.until_alarm(1.0)
    events = _twin_alarm_events(client)
    assert events, "no twin_alarm in the event log"
    assert events[-1]["data"]["signal"] == "probe_3"  # the oldest: the log is newest first
    body = client.get("/api/twin").json()
    assert body["recent"][0]["signal"] == "probe_3"
    assert "probe_3" in {a["signal"] for a in body["active"]}
    health = client.get("/api/health").json()
    assert health["status"] == "ok"  # an alarm is noted, not a fault: halting is an option
    assert "probe_3" in {a["signal"] for a in health["twin"]["active"]}

    stage.probe_errors = replace(stage.probe_errors, scale_error=(0.0, 0.0, 0.0))
    mover.hold(3.0)  # quiet for longer than the re-arm time (1 s): the alarm clears
    assert client.get("/api/health").json()["twin"]["active"] == []


def test_twin_route_refuses_a_non_finite_since(client: TestClient) -> None:
    assert client.get("/api/twin", params={"since_s": "nan"}).status_code == 422
