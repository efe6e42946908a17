"""Control: one operator in control, explicit and announced hand-over, halt from
anyone, and a run that keeps the stage, its loop mode and honest point labels."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.common.identity import holder_of, valid_name
from server.common.store import Store
from server.stage_process.console import StageConsole
from server.stage_process.gate import SetMode

POSE = {"x_um": 2.0, "y_um": 1.0, "gamma_urad": -300.0}
ALICE = {"x-operator": "alice"}
BOB = {"x-operator": "bob"}
_DEADLINE_S = 30.0
CONTROLLED = [
    ("POST", "/api/move", POSE),
    ("PUT", "/api/loop", {"mode": "closed"}),
    ("POST", "/api/jog", {"axis": "x", "step": 1.0}),
    ("POST", "/api/reset", None),
    ("POST", "/api/runs", {"n": 1}),
]


def _events(client: TestClient, kind: str) -> list[dict[str, Any]]:
    store: Store = client.app.state.stage_service.store  # type: ignore[attr-defined]
    client.app.state.stage_service.bus.stop()  # type: ignore[attr-defined]  # flush the writer
    client.app.state.stage_service.bus.start()  # type: ignore[attr-defined]
    return [e for e in store.events(500) if e["kind"] == kind]


def test_names_and_identities() -> None:
    assert valid_name("alice")
    assert valid_name("Bob_2.lab-1")
    for bad in ("", "script:1.2.3.4", "run:1", "a#b", "a b", "x" * 33, "-lead"):
        assert not valid_name(bad), bad
    assert holder_of("script:127.0.0.1#move_and_wait.py") == "script:127.0.0.1"
    assert holder_of("alice#viser") == "alice"


def test_a_page_names_itself_once_and_takes_control(client: TestClient) -> None:
    r = client.post("/api/control/claim", json={"name": "alice"})
    assert r.status_code == 200
    assert r.json() == {"holder": "alice", "run": None, "you": "alice"}
    assert "microstage_operator_8000=alice" in r.headers["set-cookie"]
    # Later requests of that page carry the name in the cookie, no header needed.
    assert client.get("/api/control").json()["you"] == "alice"
    assert client.post("/api/move", json=POSE).is_success
    client.cookies.clear()
    stranger = client.get("/api/control").json()
    assert stranger == {"holder": "alice", "run": None, "you": "script:testclient"}


def test_others_observe_until_they_take_control_explicitly(
    client: TestClient, loop: StageConsole
) -> None:
    assert client.post("/api/control/claim", headers=ALICE).json()["holder"] == "alice"
    for method, path, body in CONTROLLED:
        r = client.request(method, path, json=body, headers=BOB)
        assert r.status_code == 409, path
        assert r.json()["error"] == "ControlError"
        assert "alice is in control" in r.json()["detail"]
    assert client.get("/api/state", headers=BOB).is_success  # observing is free
    assert client.post("/api/control/claim", headers=BOB).status_code == 409  # not by accident
    taken = client.post("/api/control/claim", json={"force": True}, headers=BOB)
    assert taken.json()["holder"] == "bob"
    assert client.post("/api/move", json=POSE, headers=ALICE).status_code == 409
    assert client.post("/api/move", json=POSE, headers=BOB).is_success
    forced = [e for e in _events(client, "control") if e["data"]["forced"]]
    assert forced[-1]["data"] == {"holder": "bob", "previous": "alice", "forced": True}
    assert forced[-1]["source"] == "bob"


def test_the_one_who_lost_control_is_told_on_the_stream(client: TestClient) -> None:
    client.post("/api/control/claim", headers=ALICE)
    with client.websocket_connect("/ws", headers=ALICE) as alice_page:
        client.post("/api/control/claim", json={"force": True}, headers=BOB)
        for _ in range(300):  # ~10 s of 30 Hz state frames
            msg = alice_page.receive_json()
            kind = msg["data"].get("kind") if msg["type"] == "event" else None
            if kind == "control" and msg["data"]["data"]["previous"] == "alice":
                break  # not alice's own claim, which the stream may replay first
        else:
            pytest.fail("no control event reached the page that lost control")
    assert msg["data"]["data"] == {"holder": "bob", "previous": "alice", "forced": True}


def test_halt_is_accepted_from_anyone(client: TestClient, loop: StageConsole) -> None:
    client.post("/api/control/claim", headers=ALICE)
    assert client.post("/api/halt", headers=BOB).is_success
    loop.advance(0.01)
    assert loop.snapshot().halted
    assert client.post("/api/reset", headers=BOB).status_code == 409  # resuming is control's
    assert client.post("/api/reset", headers=ALICE).is_success


def test_a_script_takes_free_control_by_acting_and_can_release_it(client: TestClient) -> None:
    assert client.post("/api/move", json=POSE).is_success  # free: the script takes it
    assert client.get("/api/control").json()["holder"] == "script:testclient"
    assert client.post("/api/move", json=POSE, headers=ALICE).status_code == 409
    assert client.post("/api/control/release", headers=ALICE).json()["ok"] is False
    assert client.post("/api/control/release").json()["ok"] is True
    assert client.post("/api/move", json=POSE, headers=ALICE).is_success
    assert client.get("/api/control").json()["holder"] == "alice"


def test_bad_operator_name_is_422(client: TestClient) -> None:
    r = client.post("/api/control/claim", json={"name": "script:1.2.3.4"})
    assert r.status_code == 422
    assert client.get("/api/control").json()["holder"] is None


# --- runs hold the stage ---------------------------------------------------------------


class _PausedRun:
    """Blocks the run thread inside its first point's commit, while it holds the stage."""

    def __init__(self, store: Store, monkeypatch: pytest.MonkeyPatch) -> None:
        self.entered, self.go = threading.Event(), threading.Event()
        real = store.add_point
        first = [True]

        def add_point(run_id: int, loop: str, idx: int, data: Any) -> None:
            if first[0]:
                first[0] = False
                self.entered.set()
                self.go.wait(_DEADLINE_S)
            real(run_id, loop, idx, data)

        monkeypatch.setattr(store, "add_point", add_point)


@pytest.fixture
def paused(client: TestClient, monkeypatch: pytest.MonkeyPatch) -> Iterator[_PausedRun]:
    p = _PausedRun(client.app.state.stage_service.store, monkeypatch)  # type: ignore[attr-defined]
    yield p
    p.go.set()


def _wait_finished(client: TestClient, run_id: int) -> dict[str, Any]:
    active = client.app.state.stage_service.runs._active  # type: ignore[attr-defined]
    active.join(_DEADLINE_S)  # the run's thread, left to end on its own
    body: dict[str, Any] = client.get(f"/api/runs/{run_id}").json()
    assert body["status"] != "running"
    return body


def test_a_run_keeps_the_stage_and_its_mode_from_everyone_even_its_starter(
    client: TestClient, loop: StageConsole, paused: _PausedRun
) -> None:
    run_id = client.post("/api/runs", json={"n": 3, "loop": "closed"}, headers=ALICE).json()["id"]
    assert paused.entered.wait(_DEADLINE_S)
    assert loop.snapshot().mode == "closed"
    assert client.get("/api/control").json()["run"] == f"run:{run_id}"
    for who in (ALICE, BOB, {}):
        for method, path, body in [("PUT", "/api/loop", {"mode": "open"}),
                                   ("POST", "/api/reset", None), ("POST", "/api/move", POSE),
                                   ("POST", "/api/jog", {"axis": "x", "step": 1.0})]:  # fmt: skip
            r = client.request(method, path, json=body, headers=who)
            assert r.status_code == 409, (who, path)
            assert f"held by run:{run_id}" in r.json()["detail"]
    cancel = client.post(f"/api/runs/{run_id}/cancel", headers=BOB)  # cancel acts
    assert cancel.json()["ok"] is True
    paused.go.set()
    body = _wait_finished(client, run_id)
    assert body["status"] == "cancelled"
    assert [p["loop"] for p in body["points"]] == ["closed"]
    assert client.post("/api/move", json=POSE, headers=ALICE).is_success  # the stage is back


def test_halt_stops_a_run_from_anyone(
    client: TestClient, loop: StageConsole, paused: _PausedRun
) -> None:
    run_id = client.post("/api/runs", json={"n": 3, "loop": "open"}, headers=ALICE).json()["id"]
    assert paused.entered.wait(_DEADLINE_S)
    assert client.post("/api/halt", headers=BOB).is_success
    paused.go.set()
    body = _wait_finished(client, run_id)
    assert body["status"] == "cancelled"
    assert "halted" in body["message"]


def test_a_point_is_never_labelled_with_a_mode_it_was_not_taken_in(
    client: TestClient, loop: StageConsole, paused: _PausedRun
) -> None:
    """Bypass the gate (as a bug would) and switch the loop mid-run: the run fails, naming
    the point, instead of storing open-loop points as closed-loop Table III rows."""
    run_id = client.post("/api/runs", json={"n": 3, "loop": "closed"}).json()["id"]
    assert paused.entered.wait(_DEADLINE_S)
    loop.loop.enqueue(SetMode("open"))
    paused.go.set()
    body = _wait_finished(client, run_id)
    assert body["status"] == "failed"
    assert "point 1 of the closed-loop series was taken in open loop" in body["message"]
    assert [p["loop"] for p in body["points"]] == ["closed"]
    assert "closed" in body["mean_abs_error"]
    assert "open" not in body["mean_abs_error"]


def test_a_completed_run_labels_each_point_with_the_mode_it_was_taken_in(
    client: TestClient,
) -> None:
    run_id = client.post("/api/runs", json={"n": 2, "loop": "both"}).json()["id"]
    body = _wait_finished(client, run_id)
    assert body["status"] == "completed"
    assert [p["loop"] for p in body["points"]] == ["open", "open", "closed", "closed"]


def test_a_run_needs_control(client: TestClient) -> None:
    client.post("/api/control/claim", headers=ALICE)
    r = client.post("/api/runs", json={"n": 1}, headers=BOB)
    assert r.status_code == 409
    assert client.get("/api/runs").json()[0]["status"] == "failed"
