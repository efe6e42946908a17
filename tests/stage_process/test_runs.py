"""Runs of the Tables II/III protocol on the live (virtual-clock) stage, through the REST API."""

from __future__ import annotations

import csv
import io
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from numpy.testing import assert_allclose

from server.stage_process.console import StageConsole
from sim import paper
from sim.experiments.random_points import draw_points
from sim.linear import LinearKinematics
from tests.console_fixtures import wait_run_finished

FIELDS = ("x_um", "y_um", "gamma_urad")


def test_a_three_point_run_fills_the_tables(client: TestClient, loop: StageConsole) -> None:
    r = client.post("/api/runs", json={"n": 3, "seed": 4, "loop": "both"})
    assert r.status_code == 201
    run_id = r.json()["id"]
    body = wait_run_finished(client, run_id, 60.0)
    assert body["status"] == "completed", body["message"]
    assert body["points_done"] == 6
    assert [(p["loop"], p["idx"]) for p in body["points"]] == [
        ("open", 0), ("open", 1), ("open", 2), ("closed", 0), ("closed", 1), ("closed", 2),
    ]  # fmt: skip
    # The desired poses are the protocol's random points for this seed.
    expected = draw_points(
        3, 4, LinearKinematics(paper.JACOBIAN_EXPERIMENTAL), loop.stage.info.stroke
    )
    desired = [[p["desired"][f] for f in FIELDS] for p in body["points"][:3]]
    assert_allclose(desired, np.array(expected))
    for p in body["points"]:
        assert p["settled"]
        err = [abs(p["measured"][f] - p["desired"][f]) for f in FIELDS]
        assert_allclose([p["abs_error"][f] for f in FIELDS], err)
    for mode in ("open", "closed"):
        rows = [p for p in body["points"] if p["loop"] == mode]
        for f in FIELDS:
            mean = np.mean([p["abs_error"][f] for p in rows])
            assert body["mean_abs_error"][mode][f] == pytest.approx(mean)
            true_mean = np.mean([p["true_abs_error"][f] for p in rows])
            assert body["mean_true_abs_error"][mode][f] == pytest.approx(true_mean)
        assert body["paper_mean_abs_error"][mode] == paper.TABLE3_MEAN_ABS_ERROR[mode]
    snap = loop.advance(0.001)  # virtual clock: the snapshot changes only when stepped
    assert snap.owner is None  # the stage is free again
    assert snap.mode == "open"  # and back in the mode it was in

    text = client.get(f"/api/runs/{run_id}/csv")
    assert text.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(text.text)))
    assert len(rows) == 6
    assert float(rows[4]["true_gamma_urad"]) == pytest.approx(
        body["points"][4]["true"]["gamma_urad"]
    )

    listed = client.get("/api/runs").json()
    assert listed[0]["id"] == run_id
    assert listed[0]["points_done"] == 6


def test_run_holds_the_stage_and_can_be_cancelled(client: TestClient) -> None:
    run_id = client.post("/api/runs", json={"n": 100, "loop": "closed"}).json()["id"]
    busy = client.post("/api/move", json={"x_um": 1, "y_um": 0, "gamma_urad": -300})
    assert busy.status_code == 409
    assert f"run:{run_id}" in busy.json()["detail"]
    assert client.post("/api/runs", json={"n": 2}).status_code == 409  # one at a time
    assert client.post(f"/api/runs/{run_id}/cancel").json()["ok"] is True
    body = wait_run_finished(client, run_id, 60.0)
    assert body["status"] == "cancelled"
    assert body["points_done"] < 100
    assert client.post(f"/api/runs/{run_id}/cancel").json()["ok"] is False
    ok = client.post("/api/move", json={"x_um": 1, "y_um": 0, "gamma_urad": -300})
    assert ok.status_code == 200


def test_halt_stops_a_run(client: TestClient) -> None:
    run_id = client.post("/api/runs", json={"n": 100, "loop": "open"}).json()["id"]
    assert client.post("/api/halt").status_code == 200
    body = wait_run_finished(client, run_id, 60.0)
    assert body["status"] == "cancelled"
    assert "halted" in body["message"]


def test_run_progress_is_streamed(client: TestClient) -> None:
    with client.websocket_connect("/ws") as ws:
        run_id = client.post("/api/runs", json={"n": 2, "loop": "open"}).json()["id"]
        progress: list[dict[str, Any]] = []
        finished = False
        for _ in range(2000):
            msg = ws.receive_json()
            if msg["type"] != "event":
                continue
            data = msg["data"]
            if data["kind"] == "run_progress":
                progress.append(data["data"])
            if data["kind"] == "run_finished":
                finished = True
                break
    assert finished
    assert [(p["run_id"], p["idx"]) for p in progress] == [(run_id, 0), (run_id, 1)]
    assert progress[0]["point"]["desired"] is not None


def test_unknown_run_is_404(client: TestClient) -> None:
    assert client.get("/api/runs/42").status_code == 404
    assert client.get("/api/runs/42/csv").status_code == 404
    assert client.post("/api/runs/42/cancel").status_code == 404


def test_a_run_keeps_its_full_trace_as_hdf5(client: TestClient, tmp_path: Any) -> None:
    import h5py

    run_id = client.post("/api/runs", json={"n": 2, "seed": 1, "loop": "both"}).json()["id"]
    body = wait_run_finished(client, run_id, 60.0)
    assert body["status"] == "completed"
    r = client.get(f"/api/runs/{run_id}/trace.h5")
    assert r.status_code == 200
    assert r.headers["content-type"] == "application/x-hdf5"
    path = tmp_path / "downloaded.h5"
    path.write_bytes(r.content)
    with h5py.File(path) as f:
        trace = f["trace"]
        t = np.asarray(trace["t_s"])
        assert np.allclose(np.diff(t), 1e-3)  # every tick of the run, at the loop rate
        closed = np.asarray(trace["closed_loop_bool"])
        assert closed[0] == 0.0
        assert closed[-1] == 1.0  # the open points, then the closed ones
        assert f.attrs["run_id"] == run_id
        assert f.attrs["stage"] == "sim"
        assert '"seed": 1' in f.attrs["params"]
        last = [body["points"][-1]["desired"][k] for k in FIELDS]
        setpoint = [np.asarray(trace[f"setpoint_{k}"])[-1] for k in FIELDS]
        assert_allclose(setpoint, last)


def test_a_trace_of_an_unknown_run_is_404(client: TestClient) -> None:
    assert client.get("/api/runs/77/trace.h5").status_code == 404
