"""Applying a calibration to the console: /api/calibration on the stage."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from fastapi.testclient import TestClient

from server.common.calibrations import kinematics_from_wire, kinematics_to_wire
from server.common.settings import Settings
from server.in_process import create_app
from server.stage_process.console import StageConsole
from sim import paper
from sim.models import QuadraticModel, model_from_dict
from sim.workspace import StrokeRange
from tests.console_fixtures import virtual_settings

J5 = paper.JACOBIAN_EXPERIMENTAL
# A hand-made quadratic model near eq. 5 (fold 0.07 over 0…10 µm): for round trips.
C_SMALL = [
    [0.003, 0.001, 0.0, 0.002, 0.0, 0.001],
    [0.001, 0.0, 0.002, 0.0, 0.001, 0.002],
    [0.02, 0.01, 0.0, 0.01, 0.0, 0.02],
]


def _quadratic() -> dict[str, Any]:
    return QuadraticModel(J5, np.array(C_SMALL), StrokeRange(0.0, 10.0)).to_dict()


def _run(client: TestClient, timeout_s: float = 300.0, **body: Any) -> dict[str, Any]:
    r = client.post("/api/runs", json=body)
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    deadline = time.monotonic() + timeout_s
    while True:
        done: dict[str, Any] = client.get(f"/api/runs/{run_id}").json()
        if done["status"] != "running":
            assert done["status"] == "completed", done
            done["id"] = run_id
            return done
        assert time.monotonic() < deadline, done
        time.sleep(0.02)


def _open_loop_true_error(client: TestClient) -> dict[str, float]:
    done = _run(client, kind="random_points", n=11, seed=1, loop="open")
    err: dict[str, float] = done["result"]["mean_true_abs_error"]["open"]
    return err


def test_a_quadratic_calibration_from_a_run_cuts_the_open_loop_error(
    client: TestClient, loop: StageConsole
) -> None:
    before = _open_loop_true_error(client)
    cal = _run(client, kind="calibrate", design="random", model="quadratic", n_design=60,
               readings=5, n_holdout=10, seed=2)  # fmt: skip
    r = client.post("/api/calibration", json={"run_id": cal["id"]})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["active"] == 1
    assert body["model"]["kind"] == "quadratic"
    reported = body["open_loop_error"]
    assert reported["before_eq5"] == cal["result"]["validation"]["eq5"]
    assert reported["after"] == cal["result"]["validation"]["identified"]
    assert loop.kinematics.exact.kind == "quadratic"
    after = _open_loop_true_error(client)
    for dof in ("x_um", "y_um", "gamma_urad"):
        assert after[dof] < 0.5 * before[dof], (dof, before, after)
    announced = [e for e in loop.bus.since(0) if e.kind == "calibration"]
    assert [e.data["version"] for e in announced] == [1]


def test_export_and_import_round_trip(client: TestClient) -> None:
    model = _quadratic()
    validation = {"eq5": {"x_um": 0.1, "y_um": 0.1, "gamma_urad": 5.0},
                  "identified": {"x_um": 0.01, "y_um": 0.01, "gamma_urad": 0.5}}  # fmt: skip
    r = client.post("/api/calibration", json={"model": model, "validation": validation})
    assert r.status_code == 200, r.text
    assert r.json()["open_loop_error"]["after"] == validation["identified"]
    exported = client.get("/api/calibration/versions/1").json()
    assert model_from_dict(exported["model"]).to_dict() == model_from_dict(model).to_dict()
    assert exported["validation"] == validation
    doc = {"model": exported["model"], "validation": exported["validation"]}
    again = client.post("/api/calibration", json=doc)
    assert again.status_code == 200
    assert again.json()["active"] == 2
    assert client.get("/api/calibration/versions/2").json()["model"] == exported["model"]
    listing = client.get("/api/calibration").json()
    assert listing["active"] == 2
    assert [h["version"] for h in listing["history"]] == [1, 2]
    eq5 = client.get("/api/calibration/versions/eq5").json()["model"]
    assert np.array_equal(eq5["jacobian"], J5)


def test_revert_to_eq5_and_back(client: TestClient, loop: StageConsole) -> None:
    assert client.post("/api/calibration", json={"model": _quadratic()}).status_code == 200
    v1 = loop.step().kinematics_version
    assert v1 == 1
    r = client.post("/api/calibration/revert", json={"version": "eq5"})
    assert r.status_code == 200, r.text
    assert client.get("/api/calibration").json()["active"] == "eq5"
    assert loop.kinematics.exact.kind == "linear"
    assert np.array_equal(loop.kinematics.jacobian, J5)
    assert loop.step().kinematics_version == v1 + 1  # the next tick publishes it
    r = client.post("/api/calibration/revert", json={"version": 1})
    assert r.status_code == 200
    assert r.json()["model"]["kind"] == "quadratic"
    assert loop.kinematics.exact.kind == "quadratic"
    assert client.post("/api/calibration/revert", json={"version": 9}).status_code == 404


def test_bad_models_are_refused_and_change_nothing(client: TestClient, loop: StageConsole) -> None:
    folding = _quadratic()
    folding["quadratic"] = [[1.0] * 6] * 3
    flipped = J5.copy()
    flipped[1] *= -1
    rng = np.random.default_rng(3)
    tiny = {**_quadratic(), "quadratic": rng.normal(0, 0.5, (3, 6)).tolist(), "box_um": [0, 0.01]}
    for body, status, reason in (
        ({"model": {"kind": "cubic", "version": 1}}, 422, "cubic"),
        ({"model": {"kind": "linear", "version": 1, "jacobian": [[1, 2]]}}, 422, "jacobian"),
        ({}, 422, "run_id"),  # neither: the body is a model or a run, by the schema
        ({"model": _quadratic(), "run_id": 1}, 422, "run_id"),  # both
        # Well formed, but it could not control this stage: judged over the stroke, 409.
        ({"model": folding}, 409, "not be unique"),
        ({"model": {"kind": "linear", "version": 1, "jacobian": (1e4 * J5).tolist()}},
         409, "gain of 0.0001"),
        ({"model": {"kind": "linear", "version": 1, "jacobian": flipped.tolist()}},
         409, "gain of -1"),
        ({"model": tiny}, 409, "cannot control the stage"),
    ):  # fmt: skip
        r = client.post("/api/calibration", json=body)
        assert r.status_code == status, (body, r.text)
        assert reason in r.text
    assert client.post("/api/calibration", json={"run_id": 77}).status_code == 404
    assert client.get("/api/calibration").json() == {
        "active": "eq5", "kinematics_version": 0,
        "model": {"kind": "linear", "version": 1, "jacobian": J5.tolist()}, "history": [],
    }  # fmt: skip


def test_a_calibration_that_cannot_reach_the_setpoint_is_refused(
    client: TestClient, loop: StageConsole
) -> None:
    pose = J5 @ np.array([8.0, 8.0, 8.0])
    r = client.post(
        "/api/move", json=dict(zip(("x_um", "y_um", "gamma_urad"), pose.tolist(), strict=True))
    )
    assert r.status_code in (200, 202), r.text
    loop.advance(0.2)
    smaller = {"kind": "linear", "version": 1, "jacobian": (0.7 * J5).tolist()}
    r = client.post("/api/calibration", json={"model": smaller})
    assert r.status_code == 409, r.text
    assert r.json()["violations"]
    assert loop.kinematics.exact.kind == "linear"
    assert np.array_equal(loop.kinematics.jacobian, J5)


def test_restart_keeps_the_active_calibration(tmp_path: Path) -> None:
    with TestClient(create_app(virtual_settings(tmp_path))) as c:
        assert c.post("/api/calibration", json={"model": _quadratic()}).status_code == 200
    with TestClient(create_app(virtual_settings(tmp_path))) as c:
        loop: StageConsole = c.app.state.stage_service.console  # type: ignore[attr-defined]
        assert c.get("/api/calibration").json()["active"] == 1
        assert loop.kinematics.exact.to_dict() == model_from_dict(_quadratic()).to_dict()
        assert loop.loop.controller.model.to_dict() == model_from_dict(_quadratic()).to_dict()


def test_the_kinematics_crosses_the_process_link_whole(loop: StageConsole) -> None:
    loop.apply_calibration(_quadratic(), "test")
    back = kinematics_from_wire(kinematics_to_wire(loop.kinematics))
    assert back.exact.to_dict() == loop.kinematics.exact.to_dict()
    assert back.probes == loop.kinematics.probes


def _consistent(snap: Any, models: dict[int, Any]) -> None:
    """At rest, the targets are the exact inverse of the setpoint through the model whose
    version the same snapshot carries: version and targets come from one tick."""
    assert snap.fault is None
    if snap.on_target and not snap.moving:
        want = models[snap.kinematics_version % 2].inverse(np.asarray(snap.setpoint))
        assert np.allclose(snap.target_um, want, atol=1e-6), (snap, want)


def test_the_swap_is_atomic_under_a_running_loop(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path, view3d=False, realtime=False)
    with TestClient(create_app(settings)) as c:
        loop: StageConsole = c.app.state.stage_service.console  # type: ignore[attr-defined]
        assert loop.running
        pose = J5 @ np.array([4.0, 6.0, 5.0])
        r = c.post(
            "/api/move", json=dict(zip(("x_um", "y_um", "gamma_urad"), pose.tolist(), strict=True))
        )
        assert r.status_code in (200, 202), r.text
        loop.wait_on_target(r.json()["move_id"], 5.0)
        models = {0: model_from_dict({"kind": "linear", "version": 1, "jacobian": J5.tolist()}),
                  1: model_from_dict(_quadratic())}  # fmt: skip
        errors: list[BaseException] = []
        done = threading.Event()

        def swap() -> None:
            try:
                for _ in range(10):
                    loop.apply_calibration(_quadratic(), "script:testclient")
                    time.sleep(0.03)
                    loop.revert_calibration("eq5", "script:testclient")
                    time.sleep(0.03)
            except BaseException as exc:
                errors.append(exc)
            finally:
                done.set()

        threading.Thread(target=swap, daemon=True).start()
        seen, rest = 0, 0
        while not done.is_set():
            snap = loop.snapshot()
            _consistent(snap, models)
            seen += 1
            rest += snap.on_target and not snap.moving
            time.sleep(0.0005)
        assert not errors, errors
        assert loop.snapshot().kinematics_version == 20
        assert loop.wait_until(lambda s: s.on_target, 5.0)
        _consistent(loop.snapshot(), models)
        assert seen > 100
        assert rest > 0


def test_the_schema_states_the_quadratic_terms_in_the_models_order(client: TestClient) -> None:
    from sim.models import TERM_NAMES

    schemas = client.get("/openapi.json").json()["components"]["schemas"]
    terms = schemas["QuadraticModelDoc"]["properties"]["terms"]["anyOf"][0]
    assert [item["const"] for item in terms["prefixItems"]] == list(TERM_NAMES)
    assert terms["minItems"] == terms["maxItems"] == len(TERM_NAMES)
