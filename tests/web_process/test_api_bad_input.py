"""Bad input: non-finite numbers, bools, strings, out of range, unknown or missing fields."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.stage_process.console import StageConsole

GOOD_POSE = {"x_um": 1.0, "y_um": 0.0, "gamma_urad": -300.0}

BAD_VALUES: list[tuple[str, Any]] = [
    ("bool", True),
    ("string", "1.0"),
    ("null", None),
    ("list", [1.0]),
    ("object", {"value": 1.0}),
    ("out_of_range", 1e6),
]
# Non-finite numbers need raw JSON: the standard encoder would refuse to write them.
NON_FINITE = ["NaN", "Infinity", "-Infinity", "1e400"]


def _raw(client: TestClient, method: str, url: str, text: str) -> int:
    r = client.request(method, url, content=text, headers={"content-type": "application/json"})
    return r.status_code


@pytest.mark.parametrize("url", ["/api/move", "/api/check"])
@pytest.mark.parametrize("field", ["x_um", "y_um", "gamma_urad"])
@pytest.mark.parametrize(("name", "value"), BAD_VALUES)
def test_pose_fields_reject_bad_values(
    client: TestClient, loop: StageConsole, url: str, field: str, name: str, value: Any
) -> None:
    r = client.post(url, json={**GOOD_POSE, field: value})
    assert r.status_code == 422, name
    assert any(field in e["loc"] for e in r.json()["detail"])
    assert loop.advance(0.001).move_id == 0


@pytest.mark.parametrize("url", ["/api/move", "/api/check"])
@pytest.mark.parametrize("token", NON_FINITE)
def test_pose_fields_reject_non_finite(client: TestClient, url: str, token: str) -> None:
    text = f'{{"x_um": {token}, "y_um": 0, "gamma_urad": -300}}'
    assert _raw(client, "POST", url, text) == 422


@pytest.mark.parametrize("url", ["/api/move", "/api/check", "/api/jog", "/api/runs"])
def test_unknown_fields_are_refused(client: TestClient, url: str) -> None:
    body: dict[str, Any] = {"axis": "x", "step": 0.1} if url == "/api/jog" else dict(GOOD_POSE)
    if url == "/api/runs":
        body = {"n": 2}
    body["z_um"] = 1.0
    assert client.post(url, json=body).status_code == 422


@pytest.mark.parametrize("missing", ["x_um", "y_um", "gamma_urad"])
def test_missing_pose_field(client: TestClient, missing: str) -> None:
    body = {k: v for k, v in GOOD_POSE.items() if k != missing}
    assert client.post("/api/move", json=body).status_code == 422


@pytest.mark.parametrize(
    "extra",
    [
        {"wait": "yes"},
        {"wait": 1},
        {"timeout_s": 0},
        {"timeout_s": -1},
        {"timeout_s": 1e9},
        {"timeout_s": "5"},
        {"timeout_s": True},
    ],
)
def test_move_options_are_strict(client: TestClient, extra: dict[str, Any]) -> None:
    assert client.post("/api/move", json={**GOOD_POSE, **extra}).status_code == 422


@pytest.mark.parametrize(
    "body",
    [
        {"axis": "z", "step": 0.1},
        {"axis": "X", "step": 0.1},
        {"axis": "x", "step": "0.1"},
        {"axis": "x", "step": False},
        {"axis": "x", "step": 1e7},
        {"axis": "x"},
        {"step": 1.0},
    ],
)
def test_jog_rejects(client: TestClient, body: dict[str, Any]) -> None:
    assert client.post("/api/jog", json=body).status_code == 422


@pytest.mark.parametrize("token", NON_FINITE)
def test_jog_rejects_non_finite(client: TestClient, token: str) -> None:
    assert _raw(client, "POST", "/api/jog", f'{{"axis": "x", "step": {token}}}') == 422


@pytest.mark.parametrize("mode", ["OPEN", "", 1, True, None, "half"])
def test_loop_mode_rejects(client: TestClient, mode: Any) -> None:
    assert client.put("/api/loop", json={"mode": mode}).status_code == 422


@pytest.mark.parametrize(
    "body",
    [
        {"n": 0},
        {"n": 101},
        {"n": 2.5},
        {"n": "3"},
        {"n": True},
        {"seed": -1},
        {"loop": "sideways"},
        {"kind": "spiral"},
        {"settle_timeout_s": 0},
    ],
)
def test_run_request_rejects(client: TestClient, body: dict[str, Any]) -> None:
    assert client.post("/api/runs", json=body).status_code == 422


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "abc", "1e400", "1e9"])
def test_workspace_query_rejects(client: TestClient, value: str) -> None:
    assert client.get("/api/workspace", params={"gamma_urad": value}).status_code == 422


@pytest.mark.parametrize("text", ["", "{", "[]", "null", '"x"', "1"])
def test_malformed_json_is_422(client: TestClient, text: str) -> None:
    assert _raw(client, "POST", "/api/move", text) == 422


@pytest.mark.parametrize("run_id", ["0", "-1", "abc", "1.5", "99999"])
def test_bad_run_ids(client: TestClient, run_id: str) -> None:
    status = client.get(f"/api/runs/{run_id}").status_code
    assert status == (404 if run_id == "99999" else 422)
