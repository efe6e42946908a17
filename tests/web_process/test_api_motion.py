"""REST API on the simulated stage, virtual clock: moves, jogs, checks, loop, halt, reset."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from numpy.testing import assert_allclose

from server.stage_process.console import StageConsole
from sim import paper
from sim.linear import LinearKinematics
from sim.workspace import check as workspace_check

KIN = LinearKinematics(paper.JACOBIAN_EXPERIMENTAL)
# Reachable poses, chosen as images of actuator vectors well inside the 0…10 µm stroke.
REACHABLE = [
    tuple(round(float(v), 3) for v in KIN.forward(lv)) for lv in ((4, 4, 4), (6, 2, 5), (2, 7, 3))
]


def _pose(x: float, y: float, g: float) -> dict[str, float]:
    return {"x_um": x, "y_um": y, "gamma_urad": g}


def test_health_names_the_stage(client: TestClient) -> None:
    body = client.get("/api/health").json()
    assert body["status"] == "ok"
    assert body["stage"] == "sim"
    assert body["clock"] == "virtual"


def test_state_has_the_documented_shape(client: TestClient, loop: StageConsole) -> None:
    loop.advance(0.02)
    s = client.get("/api/state").json()
    assert s["loop"] == "open"
    assert s["t_s"] == pytest.approx(0.02)
    assert set(s["setpoint"]) == {"x_um", "y_um", "gamma_urad"}
    assert s["measured"] is not None
    assert s["true"] is not None
    for key in ("target_um", "measured_um", "voltage_v", "true_um"):
        assert len(s["actuators"][key]) == 3
    assert s["loop_stats"]["ticks"] == 20


@pytest.mark.parametrize("mode", ["open", "closed"])
@pytest.mark.parametrize("pose", REACHABLE)
def test_move_with_wait_arrives_on_target(
    client: TestClient, mode: str, pose: tuple[float, float, float]
) -> None:
    assert client.put("/api/loop", json={"mode": mode}).status_code == 200
    r = client.post("/api/move", json={**_pose(*pose), "wait": True, "timeout_s": 2})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["waited"] is True
    state = body["state"]
    assert state["on_target"] is True
    assert state["loop"] == mode
    assert_allclose(list(state["setpoint"].values()), pose)
    # Open loop is as good as the Jacobian (Table III: ~0.15 µm, 5 µrad); closed much better.
    tol = (0.6, 0.6, 20.0) if mode == "open" else (0.1, 0.06, 0.6)
    err = [abs(a - b) for a, b in zip(state["true"].values(), pose, strict=True)]
    assert all(e <= t for e, t in zip(err, tol, strict=True)), err
    # The targets answered are the inverse Jacobian of the setpoint.
    assert_allclose(body["targets_um"], KIN.inverse(pose), rtol=1e-9)


def test_move_without_wait_answers_at_once(client: TestClient, loop: StageConsole) -> None:
    r = client.post("/api/move", json=_pose(2.0, 1.0, -300.0))
    assert r.status_code == 200
    assert r.json()["state"] is None
    assert loop.snapshot().move_id == 0  # queued, not yet applied: the clock has not moved
    snap = loop.advance(0.001)
    assert snap.move_id == r.json()["move_id"]
    assert snap.setpoint == (2.0, 1.0, -300.0)


@pytest.mark.parametrize(
    "pose", [(30.0, 0.0, -300.0), (0.0, 0.0, 50.0), (0.0, 0.0, -900.0), (12.0, 12.0, -380.0)]
)
def test_unreachable_move_is_refused_naming_actuator_and_limit(
    client: TestClient, loop: StageConsole, pose: tuple[float, float, float]
) -> None:
    r = client.post("/api/move", json=_pose(*pose))
    assert r.status_code == 409
    body = r.json()
    expected = workspace_check(KIN, loop.stage.info.stroke, pose)  # type: ignore[arg-type]
    worst = expected.limiting
    assert worst is not None
    assert f"PZT{worst.actuator}" in body["detail"]
    assert f"its {worst.limit} of" in body["detail"]
    assert {(v["actuator"], v["limit"]) for v in body["violations"]} == {
        (v.actuator, v.limit) for v in expected.violations
    }
    assert loop.advance(0.01).setpoint == (0.0, 0.0, 0.0)  # nothing moved


def test_jogs_add_up_even_when_queued_back_to_back(client: TestClient, loop: StageConsole) -> None:
    client.post("/api/move", json=_pose(0.0, 0.0, -300.0))
    for axis, step in (("x", 0.5), ("x", 0.5), ("y", -1.0), ("gamma", 10.0)):
        assert client.post("/api/jog", json={"axis": axis, "step": step}).status_code == 200
    assert loop.advance(0.001).setpoint == pytest.approx((1.0, -1.0, -290.0))


def test_jog_out_of_the_workspace_is_refused(client: TestClient) -> None:
    client.post("/api/move", json=_pose(0.0, 0.0, -300.0))
    r = client.post("/api/jog", json={"axis": "gamma", "step": 400.0})
    assert r.status_code == 409
    assert "PZT" in r.json()["detail"]


@pytest.mark.parametrize(
    "pose", [(1.0, 0.0, -300.0), (30.0, 0.0, -300.0), (0.0, 0.0, 10.0), (-5.0, 5.0, -600.0)]
)
def test_check_is_a_dry_run(
    client: TestClient, loop: StageConsole, pose: tuple[float, float, float]
) -> None:
    body = client.post("/api/check", json=_pose(*pose)).json()
    expected = workspace_check(KIN, loop.stage.info.stroke, pose)  # type: ignore[arg-type]
    assert body["reachable"] is expected.reachable
    assert_allclose(body["targets_um"], expected.l_um)
    if expected.limiting is None:
        assert body["limiting"] is None
    else:
        assert body["limiting"]["actuator"] == expected.limiting.actuator
    assert loop.advance(0.001).move_id == 0


def test_loop_switch_is_applied(client: TestClient, loop: StageConsole) -> None:
    assert client.put("/api/loop", json={"mode": "closed"}).json()["ok"] is True
    assert loop.advance(0.001).mode == "closed"
    client.put("/api/loop", json={"mode": "open"})
    assert loop.advance(0.001).mode == "open"


def test_halt_refuses_motion_until_reset(client: TestClient, loop: StageConsole) -> None:
    client.post("/api/move", json={**_pose(3.0, 1.0, -300.0), "wait": True})
    assert client.post("/api/halt").status_code == 200
    snap = loop.advance(0.01)
    assert snap.halted
    assert not snap.moving
    refused = client.post("/api/move", json=_pose(1.0, 0.0, -300.0))
    assert refused.status_code == 409
    assert "halted" in refused.json()["detail"]
    assert client.post("/api/jog", json={"axis": "x", "step": 0.1}).status_code == 409
    assert client.post("/api/halt").status_code == 200  # halt is always accepted
    assert client.get("/api/health").json()["status"] == "halted"
    assert client.post("/api/reset").status_code == 200
    snap = loop.advance(0.05)
    assert not snap.halted
    # The reset takes the present position as the setpoint: nothing jumps back or away.
    assert_allclose(snap.setpoint, (3.0, 1.0, -300.0), atol=0.3)
    ok = client.post("/api/move", json={**_pose(1.0, 0.0, -300.0), "wait": True})
    assert ok.status_code == 200


def test_wait_timeout_is_408(client: TestClient) -> None:
    r = client.post("/api/move", json={**_pose(*REACHABLE[1]), "wait": True, "timeout_s": 0.001})
    assert r.status_code == 408
    assert "not on target" in r.json()["detail"]


@pytest.mark.parametrize("gamma", [-600.0, -382.0, -100.0])
def test_workspace_polygon_matches_the_checker(
    client: TestClient, loop: StageConsole, gamma: float
) -> None:
    body = client.get("/api/workspace", params={"gamma_urad": gamma}).json()
    assert body["stroke_min_um"] == loop.stage.info.stroke.min_um
    assert body["gamma_range_urad"][0] < gamma < body["gamma_range_urad"][1]
    poly = body["polygon_xy_um"]
    assert 3 <= len(poly) <= 6
    stroke = loop.stage.info.stroke
    for x, y in poly:  # vertices lie on the boundary: reachable up to rounding
        assert workspace_check(KIN, stroke, (x, y, gamma), tol_um=1e-6).reachable  # type: ignore[arg-type]
    cx = sum(p[0] for p in poly) / len(poly)
    cy = sum(p[1] for p in poly) / len(poly)
    assert client.post("/api/check", json=_pose(cx, cy, gamma)).json()["reachable"]


def test_workspace_outside_gamma_range_is_empty(client: TestClient) -> None:
    body = client.get("/api/workspace", params={"gamma_urad": 100.0}).json()
    assert body["polygon_xy_um"] == []
