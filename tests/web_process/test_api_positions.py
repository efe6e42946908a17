"""Saved positions on the server: shared by every client, kept across restarts, refused
clearly when the name, the pose or the file is bad."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from server.in_process import create_app
from server.web_process.api import positions
from tests.console_fixtures import virtual_settings

POSE = {"x_um": 1.5, "y_um": -2.25, "gamma_urad": -380.0}


def test_saved_positions_are_shared_and_survive_a_restart(tmp_path: Path) -> None:
    with TestClient(create_app(virtual_settings(tmp_path))) as a:
        assert a.get("/api/positions").json() == []
        r = a.put("/api/positions/centre", json=POSE, headers={"X-Operator": "alice"})
        assert r.status_code == 200, r.text
        assert r.json()["saved_by"] == "alice"
        a.put("/api/positions/edge x", json={**POSE, "x_um": 10.0})
    with TestClient(create_app(virtual_settings(tmp_path))) as b:  # another process, later
        rows = b.get("/api/positions").json()
    assert [r["name"] for r in rows] == ["centre", "edge x"]
    assert {k: rows[0][k] for k in POSE} == POSE
    assert rows[1]["x_um"] == 10.0


def test_saving_a_name_again_replaces_it_in_place(client: TestClient) -> None:
    for name in ("a", "b", "c"):
        client.put(f"/api/positions/{name}", json=POSE)
    client.put("/api/positions/b", json={**POSE, "y_um": 7.0})
    rows = client.get("/api/positions").json()
    assert [r["name"] for r in rows] == ["a", "b", "c"]
    assert rows[1]["y_um"] == 7.0


def test_forgetting_a_position(client: TestClient) -> None:
    client.put("/api/positions/here", json=POSE)
    r = client.delete("/api/positions/here")
    assert r.status_code == 200
    assert r.json()["ok"] is True
    assert client.get("/api/positions").json() == []
    missing = client.delete("/api/positions/here")
    assert missing.status_code == 404
    assert "here" in missing.json()["detail"]


@pytest.mark.parametrize("name", [" lead", "trail ", "a/b", "x" * 41, "semi;colon", "-dash"])
def test_bad_names_are_refused(client: TestClient, name: str) -> None:
    r = client.put(f"/api/positions/{name}", json=POSE)
    assert r.status_code in (404, 422), r.text  # a slash is another path: no such route
    assert client.get("/api/positions").json() == []


@pytest.mark.parametrize(
    "body",
    [
        {"x_um": 1.0, "y_um": 0.0},  # missing γ
        {**POSE, "x_um": "1.0"},  # a string is no number
        {**POSE, "x_um": True},
        {**POSE, "x_um": 5000.0},  # beyond any stroke: a typo
        {**POSE, "z_um": 0.0},  # unknown field
    ],
)
def test_bad_poses_are_refused(client: TestClient, body: dict[str, object]) -> None:
    r = client.put("/api/positions/p", json=body)
    assert r.status_code == 422, r.text
    assert client.get("/api/positions").json() == []


def test_the_list_is_bounded(client: TestClient, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(positions, "MAX_POSITIONS", 2)
    client.put("/api/positions/a", json=POSE)
    client.put("/api/positions/b", json=POSE)
    full = client.put("/api/positions/c", json=POSE)
    assert full.status_code == 409
    assert "at most 2" in full.json()["detail"]
    assert client.put("/api/positions/b", json=POSE).status_code == 200  # replacing still works


def test_an_unreadable_file_is_a_clear_503(tmp_path: Path) -> None:
    (tmp_path / positions.FILE_NAME).write_text("{not json")
    with TestClient(create_app(virtual_settings(tmp_path))) as c:
        r = c.get("/api/positions")
    assert r.status_code == 503
    assert positions.FILE_NAME in r.json()["detail"]


_NAMES = st.from_regex(r"\A[A-Za-z0-9][A-Za-z0-9 ._()+-]{0,38}[A-Za-z0-9.()+-]\Z")
_UM = st.floats(-1000.0, 1000.0, allow_nan=False)


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(name=_NAMES, x=_UM, y=_UM, g=st.floats(-1e5, 1e5, allow_nan=False))
def test_save_and_read_back_round_trip(
    client: TestClient, name: str, x: float, y: float, g: float
) -> None:
    r = client.put(f"/api/positions/{name}", json={"x_um": x, "y_um": y, "gamma_urad": g})
    assert r.status_code == 200, r.text
    row = next(p for p in client.get("/api/positions").json() if p["name"] == name)
    assert (row["x_um"], row["y_um"], row["gamma_urad"]) == (x, y, g)
    assert math.isfinite(row["saved_s"])
