"""REST scans on the simulated stage, virtual clock: verify, refuse in words, run, follow,
export; the progress on the event stream."""

from __future__ import annotations

import io
from typing import Any

import h5py
import pytest
from fastapi.testclient import TestClient

from tests.console_fixtures import wait_finished

RASTER = {"line_rate_hz": 10.0, "lines": 4, "points_per_line": 40}


def _finished(client: TestClient, scan_id: int, timeout_s: float = 120.0) -> dict[str, Any]:
    return wait_finished(client, f"/api/scans/{scan_id}", timeout_s)


def test_verify_only_answers_the_verification_and_moves_nothing(client: TestClient) -> None:
    before = client.get("/api/state").json()["setpoint"]
    r = client.post("/api/scans", json={**RASTER, "verify_only": True})
    assert r.status_code == 200, r.text
    v = r.json()
    assert v["ok"] is True
    assert v["violations"] == []
    assert v["time_scale"] == 1.0
    assert v["plan"] == {"method": "stream", "rate_hz": 1000.0, "rate_cycles": 0}
    assert v["stage"] == "sim"
    assert {"element", "quantity", "value", "unit", "limit", "where"} <= set(v["worst"])
    assert v["limits"]["stroke_max_um"] == 10.0
    assert client.get("/api/scans").json() == []
    assert client.get("/api/state").json()["setpoint"] == before


def test_a_path_the_plant_cannot_follow_is_refused_naming_the_limit(client: TestClient) -> None:
    r = client.post("/api/scans", json={"line_rate_hz": 2000.0, "lines": 100})
    assert r.status_code == 409, r.text
    body = r.json()
    assert body["error"] == "ScanRefused"
    limits = {v["limit"] for v in body["violations"]}
    assert {"pzt_velocity", "pzt_acceleration", "amplifier_current", "follow"} <= limits
    assert body["time_scale"] > 10
    assert "times slower" in body["detail"]
    assert client.get("/api/scans").json() == []  # nothing was started


def test_a_path_beyond_the_workspace_is_refused_with_no_time_scale(client: TestClient) -> None:
    r = client.post("/api/scans", json={**RASTER, "center_um": [13.0, 0.0]})
    assert r.status_code == 409, r.text
    body = r.json()
    assert body["time_scale"] is None
    assert "no time scale fits it" in body["detail"]
    workspace = [v for v in body["violations"] if v["limit"] == "workspace"]
    assert workspace
    assert workspace[0]["element"].startswith("PZT")


@pytest.mark.parametrize(
    ("body", "where"),
    [
        ({"lines": 4}, "give exactly one of line_rate_hz and pixel_time_s"),
        ({**RASTER, "pattern": "lissajous", "lines": 5}, "even number of lines"),
        ({**RASTER, "center_um": [1.0]}, "center_um"),
        ({**RASTER, "line_rate_hz": "10"}, "line_rate_hz"),
        ({**RASTER, "speed": 3}, "speed"),
    ],
)
def test_invalid_scans_are_422_naming_the_field(
    client: TestClient, body: dict[str, Any], where: str
) -> None:
    r = client.post("/api/scans", json=body)
    assert r.status_code == 422, r.text
    assert where in r.text


def test_a_scan_runs_and_reports_per_line_tracking_error(client: TestClient) -> None:
    r = client.post("/api/scans", json=RASTER)
    assert r.status_code == 201, r.text
    scan_id = r.json()["id"]
    s = _finished(client, scan_id)
    assert s["status"] == "completed", s["message"]
    assert (s["method"], s["stage"], s["progress"]["phase"]) == ("stream", "sim", "streaming")
    assert len(s["lines"]) == 4
    for line in s["lines"]:
        assert line["rms_true_um"] is not None
        assert line["peak_true_um"] >= line["rms_true_um"]
        assert line["rms_measured_um"] > 0
    assert s["summary"]["lines"] == 4
    assert s["params"]["line_rate_hz"] == 10.0
    listed = client.get("/api/scans").json()
    assert [x["id"] for x in listed] == [scan_id]
    assert listed[0]["lines"] == []
    csv = client.get(f"/api/scans/{scan_id}/csv")
    assert csv.status_code == 200
    assert csv.headers["content-type"].startswith("text/csv")
    assert csv.text.splitlines()[0].startswith("scan_id,t_s,")
    h5 = client.get(f"/api/scans/{scan_id}/trace.h5")
    assert h5.status_code == 200
    with h5py.File(io.BytesIO(h5.content)) as f:
        assert f["samples"]["true_y_um"].attrs["unit"] == "µm"
    events = {e["kind"] for e in client.get("/api/events", params={"limit": 500}).json()}
    assert {"scan_started", "scan_progress", "scan_finished"} <= events


def test_unknown_scans_are_404_and_a_finished_one_is_not_stopped(client: TestClient) -> None:
    assert client.get("/api/scans/99").status_code == 404
    assert client.get("/api/scans/99/csv").status_code == 404
    assert client.post("/api/scans/99/stop").status_code == 404
    scan_id = client.post("/api/scans", json=RASTER).json()["id"]
    _finished(client, scan_id)
    r = client.post(f"/api/scans/{scan_id}/stop")
    assert r.status_code == 200
    assert r.json() == {"ok": False, "message": f"scan {scan_id} is not running"}


def test_a_halted_stage_refuses_a_scan(client: TestClient) -> None:
    client.post("/api/halt")
    r = client.post("/api/scans", json=RASTER)
    assert r.status_code == 409, r.text
    assert "halted" in r.json()["detail"]
