"""The page's extra read-only routes: event history, per-axis reach, the run CSV's metadata."""

from __future__ import annotations

import csv
import io
import time
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.stage_process.console import StageConsole
from sim.types import Pose
from sim.workspace import check

MID_GAMMA_URAD = -380.0


def _events(client: TestClient, **params: Any) -> list[dict[str, Any]]:
    """The log as the store has it once the writer thread caught up (bounded wait)."""
    deadline = time.monotonic() + 5.0
    while True:
        body: list[dict[str, Any]] = client.get("/api/events", params=params).json()
        if any(e["kind"] == "halt" for e in body) or time.monotonic() > deadline:
            return body
        time.sleep(0.02)


def test_events_are_newest_first_with_who_and_since(client: TestClient) -> None:
    client.post("/api/move", json={"x_um": 0, "y_um": 0, "gamma_urad": MID_GAMMA_URAD})
    client.put("/api/loop", json={"mode": "closed"})
    client.post("/api/halt", headers={"X-Client": "console"})
    body = _events(client)
    kinds = [e["kind"] for e in body]
    assert kinds[:3] == ["halt", "loop", "move"]
    assert body[0]["source"] == "script:testclient#console"
    assert body[1]["data"] == {"mode": "closed"}
    seqs = [e["seq"] for e in body]
    assert seqs == sorted(seqs, reverse=True)
    later = client.get("/api/events", params={"since_seq": body[1]["seq"]}).json()
    assert [e["kind"] for e in later] == ["halt"]
    assert len(client.get("/api/events", params={"limit": 2}).json()) == 2


@pytest.mark.parametrize("bad", [{"limit": 0}, {"limit": 5000}, {"since_seq": -1}])
def test_events_refuse_bad_queries(client: TestClient, bad: dict[str, int]) -> None:
    assert client.get("/api/events", params=bad).status_code == 422


def test_reach_ends_exactly_on_a_pzt_limit(client: TestClient, loop: StageConsole) -> None:
    pose = Pose(1.0, -2.0, MID_GAMMA_URAD)
    body = client.get("/api/reach", params=pose._asdict()).json()
    assert body["reachable"]
    stroke = loop.stage.info.stroke
    for k, axis in enumerate(("x_um", "y_um", "gamma_urad")):
        r = body[axis]
        assert r["min"] < pose[k] < r["max"]
        for end, why in ((r["min"], r["min_limit"]), (r["max"], r["max_limit"])):
            at = list(pose)
            at[k] = end
            l_um = loop.kinematics.inverse(np.asarray(at))
            pzt, side = int(why[3]) - 1, why.split()[1]
            assert l_um[pzt] == pytest.approx(getattr(stroke, f"{side}_um"), abs=1e-9)
            assert check(loop.kinematics, stroke, Pose(*at)).reachable
            at[k] = end + (1e-3 if end == r["max"] else -1e-3)
            assert not check(loop.kinematics, stroke, Pose(*at)).reachable


def test_reach_defaults_to_the_setpoint_and_says_unreachable(
    client: TestClient, loop: StageConsole
) -> None:
    client.post("/api/move", json={"x_um": 0.5, "y_um": 0, "gamma_urad": MID_GAMMA_URAD})
    loop.advance(0.002)  # virtual clock: the snapshot takes the move on the next tick
    body = client.get("/api/reach").json()
    assert body["pose"] == {"x_um": 0.5, "y_um": 0.0, "gamma_urad": MID_GAMMA_URAD}
    far = client.get("/api/reach", params={"x_um": 200, "y_um": 0, "gamma_urad": 0}).json()
    assert far["reachable"] is False
    assert far["x_um"] is None
    assert client.get("/api/reach", params={"x_um": "nan"}).status_code == 422


def test_run_csv_rows_carry_the_run_metadata(client: TestClient) -> None:
    run_id = client.post("/api/runs", json={"n": 1, "seed": 7, "loop": "open"}).json()["id"]
    deadline = time.monotonic() + 60
    while client.get(f"/api/runs/{run_id}").json()["status"] == "running":
        assert time.monotonic() < deadline
        time.sleep(0.02)
    rows = list(csv.DictReader(io.StringIO(client.get(f"/api/runs/{run_id}/csv").text)))
    assert len(rows) == 1
    row = rows[0]
    assert (row["run_id"], row["seed"], row["loops"], row["stage"]) == (
        str(run_id),
        "7",
        "open",
        "sim",
    )
    assert row["started_utc"].endswith("+00:00")
    assert "measured_x_um" in row
