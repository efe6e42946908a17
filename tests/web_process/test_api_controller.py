"""GET/PUT /api/controller: validated (stability included), applied, persisted, logged."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.in_process import create_app
from tests.console_fixtures import virtual_settings


def test_get_lists_the_parameters_with_units(client: TestClient) -> None:
    body = client.get("/api/controller").json()
    params = body["parameters"]
    assert {"ki_per_s", "tolerance_x_um", "settle_window_s", "jerk_um_per_s3"} <= set(params)
    assert "jacobian" in body["read_only"]


def test_put_changes_applies_logs_and_persists(client: TestClient, tmp_path: Path) -> None:
    r = client.put("/api/controller", json={"ki_per_s": 250.0, "settle_window_s": 0.003})
    assert r.status_code == 200, r.text
    assert r.json()["parameters"]["ki_per_s"] == 250.0
    assert client.get("/api/controller").json()["parameters"]["settle_window_s"] == 0.003
    events = client.app.state.stage_service.bus.since(0)  # type: ignore[attr-defined]
    assert any(e.kind == "controller" and e.data["changes"]["ki_per_s"] == 250.0 for e in events)
    with TestClient(create_app(virtual_settings(tmp_path))) as again:
        assert again.get("/api/controller").json()["parameters"]["ki_per_s"] == 250.0


@pytest.mark.parametrize(
    ("changes", "status", "why"),
    [
        ({"ki_per_s": 1000.0}, 409, "pole"),
        ({"ki_per_s": 1e9}, 422, "ki_per_s"),
        ({"velocity_um_per_s": 1e-300}, 422, "velocity_um_per_s"),
        ({"servo_lag_s": 0.5}, 422, "servo_lag_s"),
        ({"jacobian": 1.0}, 422, "jacobian"),
        ({"stroke_max_um": 20.0}, 422, "stroke_max_um"),
        ({"kii_per_s": 1.0}, 422, "kii_per_s"),
        ({"ki_per_s": "300"}, 422, "ki_per_s"),
        ({"ki_per_s": True}, 422, "ki_per_s"),
        ({"ki_per_s": -1.0}, 422, "ki_per_s"),
        ({"mismatch_ratio": 1.0}, 422, "mismatch_ratio"),
    ],
)
def test_bad_sets_are_refused_and_nothing_changes(
    client: TestClient, changes: dict[str, object], status: int, why: str
) -> None:
    before = client.get("/api/controller").json()
    r = client.put("/api/controller", json=changes)
    assert r.status_code == status
    assert why in r.text
    assert client.get("/api/controller").json() == before


def test_the_schema_names_every_tunable_parameter() -> None:
    from server.web_process.api.controller import ControllerIn
    from sim.controller_config import READ_ONLY_FIELDS as READ_ONLY_PARAMETERS
    from sim.controller_config import ControllerConfig

    tunable = set(ControllerConfig().to_dict()) - READ_ONLY_PARAMETERS
    assert set(ControllerIn.model_fields) == tunable


def test_an_empty_change_set_changes_nothing(client: TestClient) -> None:
    before = client.get("/api/controller").json()
    r = client.put("/api/controller", json={})
    assert r.status_code == 200
    assert r.json() == before
