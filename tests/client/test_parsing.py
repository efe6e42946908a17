"""Answers a newer (or broken) server might send: unknown fields kept, missing ones named."""

from __future__ import annotations

import json
from typing import Any

import httpx
import pytest

from server.client import Client, DisconnectedError, ProtocolError, RefusedError, ServerError

STATE: dict[str, Any] = {
    "t_s": 1.5,
    "loop": "open",
    "setpoint": {"x_um": 1, "y_um": 0.0, "gamma_urad": -300.0},
    "measured": {"x_um": 1.01, "y_um": 0.0, "gamma_urad": -300.1},
    "true": None,
    "actuators": {
        "target_um": [1.0, 2.0, 3.0],
        "measured_um": [1.0, 2.0, 3.0],
        "voltage_v": [10.0, 20.0, 30.0],
        "true_um": None,
        "saturated": [False, False, False],
    },
    "on_target": True,
    "on_target_axes": {"x": True, "y": True, "gamma": True},
    "moving": False,
    "halted": False,
    "fault": None,
    "connected": True,
    "move_id": 3,
    "owner": None,
    "tick": 1500,
}


def _client(status: int, body: object) -> Client:
    def answer(request: httpx.Request) -> httpx.Response:
        return httpx.Response(status, content=json.dumps(body).encode())

    return Client("http://console.test", transport=httpx.MockTransport(answer))


def test_unknown_fields_are_kept_aside() -> None:
    newer = {**STATE, "processes": {"stage": "up"}, "recorder": [1, 2]}
    with _client(200, newer) as c:
        state = c.state()
    assert state.setpoint.x_um == 1.0
    assert isinstance(state.setpoint.x_um, float)
    assert state.true is None  # hardware: no truth
    assert state.extra == {"processes": {"stage": "up"}, "recorder": [1, 2]}


def test_a_missing_field_is_named() -> None:
    broken = {k: v for k, v in STATE.items() if k != "move_id"}
    with _client(200, broken) as c, pytest.raises(ProtocolError, match="move_id"):
        c.state()


def test_a_mistyped_field_is_named() -> None:
    with (
        _client(200, {**STATE, "on_target": "yes"}) as c,
        pytest.raises(ProtocolError, match="on_target"),
    ):
        c.state()


def test_health_gains_fields_without_breaking() -> None:
    body = {"status": "ok", "stage": "sim", "version": "0.2.0", "loop_running": True,
            "processes": {"web": "up", "stage": "up"}}  # fmt: skip
    with _client(200, body) as c:
        health = c.health()
    assert health.extra["processes"] == {"web": "up", "stage": "up"}


def test_503_is_disconnected() -> None:
    body = {"detail": "the stage is not connected", "error": "NotConnectedError", "violations": []}
    with _client(503, body) as c, pytest.raises(DisconnectedError) as info:
        c.move(1.0, 0.0, -300.0)
    assert info.value.status_code == 503
    assert info.value.error == "NotConnectedError"


def test_a_409_without_violations_is_still_refused() -> None:
    held = _client(409, {"detail": "the stage is held by run 4", "error": "FaultError"})
    with held, pytest.raises(RefusedError, match="held") as info:
        held.jog("x", 1.0)
    assert info.value.violations == ()


def test_an_unexpected_status_is_a_server_error() -> None:
    with _client(500, {"detail": "boom"}) as c, pytest.raises(ServerError, match="500"):
        c.halt()
