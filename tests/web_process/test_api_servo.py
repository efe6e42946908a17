"""The inner servo per PZT from the API (GCS's SVO): switched only while halted, read back
in the state, off means voltage mode, and Reset waits for every servo to be on."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.stage_process.console import StageConsole


def servo(client: TestClient, pzt: list[int], on: bool) -> Any:
    return client.put("/api/servo", json={"pzt": pzt, "on": on})


def state(client: TestClient) -> dict[str, Any]:
    body: dict[str, Any] = client.get("/api/state").json()
    return body


def test_the_servo_is_switched_only_while_halted(client: TestClient) -> None:
    refused = servo(client, [1], False)
    assert refused.status_code == 409, refused.text
    assert "press HALT first" in refused.json()["detail"]
    assert state(client)["actuators"]["servo_on"] == [True, True, True]


def test_servo_off_holds_the_voltage_and_reset_waits_for_it(
    client: TestClient, loop: StageConsole
) -> None:
    assert client.post("/api/halt").status_code == 200
    off = servo(client, [2], False)
    assert off.status_code == 200, off.text
    assert off.json()["servo_on"] == [True, False, True]
    assert state(client)["actuators"]["servo_on"] == [True, False, True]
    kinds = [(e["kind"], e["data"]) for e in client.get("/api/events").json()]
    assert ("servo", {"servo_on": {"2": False}}) in kinds

    # Voltage mode: PZT 2 holds the voltage it had, whatever the servo would have done.
    held = state(client)["actuators"]["voltage_v"][1]
    loop.loop.wait_until(lambda s: False, 0.05)  # 50 ticks of the virtual clock
    assert state(client)["actuators"]["voltage_v"][1] == pytest.approx(held, abs=1e-9)

    refused = client.post("/api/reset")
    assert refused.status_code == 409, refused.text
    assert "servo of PZT 2 is off" in refused.json()["detail"]
    on = servo(client, [1, 2, 3], True)
    assert on.json()["servo_on"] == [True, True, True]
    assert client.post("/api/reset").status_code == 200
    moved = client.post("/api/move", json={"x_um": 1, "y_um": 0, "gamma_urad": -300, "wait": True})
    assert moved.status_code == 200, moved.text


@pytest.mark.parametrize(
    "body",
    [{"pzt": [4], "on": False}, {"pzt": [], "on": False}, {"pzt": [1, 1], "on": True},
     {"pzt": [1], "on": "off"}, {"pzt": [1]}],
)  # fmt: skip
def test_bad_servo_requests_are_refused_and_change_nothing(
    client: TestClient, body: dict[str, Any]
) -> None:
    client.post("/api/halt")
    reply = client.put("/api/servo", json=body)
    assert reply.status_code == 422, reply.text
    assert state(client)["actuators"]["servo_on"] == [True, True, True]
