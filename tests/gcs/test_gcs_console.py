"""The whole console on ``--stage gcs`` against the emulator over TCP, on the wall clock:
the API works unchanged, and every link fault ends halted and reported, then recovers.

The console and the emulator share this interpreter here (a real setup has two
processes), so the loop runs slower than it would; every wait is for a condition with a
deadline, never a fixed sleep.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.common.settings import Settings
from server.emulator import EmulatorServer
from server.gcs.watch import FROZEN_TICKS
from server.in_process import create_app
from tests.gcs.fixtures import running_emulator, wait_until

pytestmark = pytest.mark.slow


@contextmanager
def console(emu: EmulatorServer, data_dir: Path, timeout_s: float = 0.5) -> Iterator[TestClient]:
    settings = Settings(
        stage="gcs", stage_options={"address": f"127.0.0.1:{emu.port}", "timeout_s": timeout_s},
        data_dir=data_dir, view3d=False, realtime=False, loop_hz=500,
    )  # fmt: skip
    with TestClient(create_app(settings)) as client:
        client.app.state.stage_service.console.loop.supervisor.backoff_s = (0.1, 0.5)  # type: ignore[attr-defined]
        yield client


def health(client: TestClient) -> dict[str, Any]:
    reply = client.get("/api/health")
    assert reply.status_code == 200
    body: dict[str, Any] = reply.json()
    return body


def move(client: TestClient, **pose: float) -> Any:
    body = {"x_um": 0.0, "y_um": 0.0, "gamma_urad": -300.0, **pose, "wait": True, "timeout_s": 5}
    return client.post("/api/move", json=body)


def test_health_names_the_controller_and_moves_work_open_and_closed(tmp_path: Path) -> None:
    with running_emulator() as emu, console(emu, tmp_path) as client:
        h = health(client)
        assert (h["status"], h["stage"]) == ("ok", "gcs")
        assert "E-727" in h["identity"]
        reply = move(client, x_um=1.0, y_um=-1.0, gamma_urad=-400.0)
        assert reply.status_code == 200, reply.text
        assert client.put("/api/loop", json={"mode": "closed"}).status_code == 200
        reply = move(client, x_um=2.0, y_um=1.0, gamma_urad=-350.0)
        assert reply.status_code == 200, reply.text
        measured = client.get("/api/state").json()["measured"]
        assert measured["x_um"] == pytest.approx(2.0, abs=0.1)
        assert measured["gamma_urad"] == pytest.approx(-350.0, abs=2.0)
        assert emu.device.counts["MOV"] > 0


def test_lost_link_halts_reports_within_3_s_and_reconnects_after_a_restart(
    tmp_path: Path,
) -> None:
    emu = EmulatorServer(_fresh(), port=0)
    emu.start()
    port = emu.port
    with console(emu, tmp_path) as client:
        assert move(client, gamma_urad=-300.0).status_code == 200
        t0 = time.monotonic()
        emu.stop()  # the controller powers off
        wait_until(lambda: health(client)["status"] != "ok", 3.0, "health to leave ok")
        print(f"lost link reported after {time.monotonic() - t0:.3f} s")
        assert health(client)["status"] == "disconnected"
        assert move(client, gamma_urad=-200.0).status_code == 503
        first_identity = health(client)["identity"]
        from server.emulator import EmulatedController, Firmware

        other = EmulatedController(seed=3, firmware=Firmware(serial="EMU0000002"))
        emu2 = EmulatorServer(other, port=port)  # another unit on the same address
        emu2.start()
        try:
            t1 = time.monotonic()
            wait_until(lambda: _reconnected(client), 5.0, "the reconnect")
            print(f"reconnected {time.monotonic() - t1:.3f} s after the restart")
            assert emu2.device.counts["MOV"] == 0  # reconnecting moved nothing
            held = client.get("/api/state").json()["actuators"]["target_um"]
            assert held == pytest.approx([0.0, 0.0, 0.0], abs=0.01)  # where its servo closed
            assert client.post("/api/reset").status_code == 200
            wait_until(lambda: health(client)["status"] == "ok", 3.0, "the reset")
            assert move(client, gamma_urad=-250.0).status_code == 200
            assert "EMU0000002" in health(client)["identity"]  # the unit it talks to now
            assert health(client)["identity"] != first_identity
        finally:
            emu2.stop()


def test_a_console_restart_never_moves_the_controller(tmp_path: Path) -> None:
    with running_emulator() as emu:
        with console(emu, tmp_path) as client:
            assert move(client, x_um=1.0, gamma_urad=-300.0).status_code == 200
            held = client.get("/api/state").json()["actuators"]["target_um"]
        wait_until(lambda: emu.session is not None and emu.session.closed.is_set(), 3.0)
        moves = emu.device.counts["MOV"]
        with console(emu, tmp_path) as client:
            state = client.get("/api/state").json()
            assert state["actuators"]["target_um"] == pytest.approx(held, abs=1e-6)
            assert emu.device.counts["MOV"] == moves


@pytest.mark.parametrize(
    ("fault", "status"),
    [
        ("EMU DROP 1", "disconnected"),
        ("EMU DISCONNECT 1", "disconnected"),
        ("EMU NAN 5", "fault"),
        ("EMU FREEZE 4", "fault"),
    ],
)
def test_each_link_fault_ends_halted_and_reported(tmp_path: Path, fault: str, status: str) -> None:
    # 1 s, not 0.5 s: the emulator shares this process's GIL with the loop, and on a loaded
    # CI machine a healthy tick once waited past 0.5 s (its late answer then made the link
    # untrustworthy, as it must). A freeze is still told within two timeouts.
    timeout_s = 1.0
    with running_emulator() as emu, console(emu, tmp_path, timeout_s) as client:
        assert client.put("/api/loop", json={"mode": "closed"}).status_code == 200
        assert move(client, gamma_urad=-300.0).status_code == 200
        t0 = time.monotonic()
        emu.device.execute(fault)  # as typed on the emulator's terminal
        react_s = 2 * timeout_s + 1.0
        if "FREEZE" in fault:  # told after FROZEN_TICKS identical readings, at the loop's rate
            react_s += 1.5 * FROZEN_TICKS / client.app.state.stage_service.console.rate_hz  # type: ignore[attr-defined]
        wait_until(lambda: health(client)["status"] != "ok", react_s, f"the reaction to {fault}")
        took = time.monotonic() - t0
        h = health(client)
        print(f"{fault}: {h['status']} after {took:.3f} s: {h['reason']}")
        assert h["status"] == status
        if status == "disconnected":
            wait_until(lambda: _reconnected(client), 5.0, "the reconnect")
        else:
            emu.device.execute("EMU CLEAR")
        assert client.post("/api/reset").status_code == 200
        wait_until(lambda: health(client)["status"] == "ok", 3.0, "the reset")


def test_a_forced_device_error_faults_the_console_with_its_code(tmp_path: Path) -> None:
    with running_emulator() as emu, console(emu, tmp_path) as client:
        emu.device.execute("EMU ERROR 302")
        reply = move(client, gamma_urad=-300.0)
        assert reply.status_code in (200, 409, 502)  # the loop faults on its next tick
        wait_until(lambda: health(client)["status"] == "fault", 3.0, "the fault")
        assert "302" in (health(client)["reason"] or "")


def _faults(client: TestClient) -> int:
    """The fault events logged so far (one per fault the loop took)."""
    events = client.get("/api/events").json()
    return sum(1 for e in events if e["kind"] == "fault")


def _reconnected(client: TestClient) -> bool:
    """Back on the link, and held: halted, or faulted until a reset re-arms it."""
    return health(client)["status"] in ("halted", "fault")


def _fresh() -> Any:
    from server.emulator import EmulatedController

    return EmulatedController(seed=3)


def test_a_refused_controller_keeps_the_console_halted_until_cleared(tmp_path: Path) -> None:
    from server.emulator import Firmware
    from server.gcs.params import ANALOG_TARGET

    unsafe = Firmware(parameters={("2", ANALOG_TARGET): 4.0})
    with running_emulator(firmware=unsafe) as emu, console(emu, tmp_path) as client:
        wait_until(lambda: health(client)["status"] == "fault", 3.0, "the refusal")
        reason = health(client)["reason"] or ""
        assert "0x06000500 of axis 2" in reason
        assert "POST /api/reset" in reason
        assert move(client, gamma_urad=-300.0).status_code == 409
        assert emu.device.counts["MOV"] == emu.device.counts["#24"] == 0  # nothing was sent
        before = _faults(client)
        assert client.post("/api/reset").status_code == 200  # not cleared yet: faults again
        wait_until(lambda: _faults(client) > before, 3.0, "the refusal again")
        emu.device.execute("SPA 2 0x06000500 0")  # the operator clears it on the controller
        assert client.post("/api/reset").status_code == 200
        wait_until(lambda: health(client)["status"] == "ok", 3.0, "the reset")
        reply = move(client, gamma_urad=-300.0)
        assert reply.status_code == 200, reply.text


def test_a_servo_that_drops_faults_the_console_within_a_second(tmp_path: Path) -> None:
    with running_emulator() as emu, console(emu, tmp_path, timeout_s=1.0) as client:
        assert move(client, gamma_urad=-300.0).status_code == 200
        t0 = time.monotonic()
        emu.device.execute("EMU SERVO_DROP 3")
        wait_until(lambda: health(client)["status"] == "fault", 3.0, "the dropped servo")
        took = time.monotonic() - t0
        print(f"servo drop reported after {took:.3f} s")
        assert "servo of axis 3 switched off without an operator's action" in (
            health(client)["reason"] or ""
        )
        assert took < 1.0


def test_the_operator_switches_a_servo_over_the_link_and_the_watch_calls_it_no_drop(
    tmp_path: Path,
) -> None:
    with running_emulator() as emu, console(emu, tmp_path) as client:
        assert client.put("/api/servo", json={"pzt": [1], "on": False}).status_code == 409
        assert client.post("/api/halt").status_code == 200
        off = client.put("/api/servo", json={"pzt": [1], "on": False})
        assert off.status_code == 200, off.text
        assert off.json()["servo_on"] == [False, True, True]
        assert emu.device.plant.servo[0] < 0.5  # the controller's own SVO state
        wait_until(lambda: client.get("/api/state").json()["actuators"]["servo_on"][0] is False)
        polls = emu.device.counts["SVO?"]  # the watch reads SVO? back at its own rate
        wait_until(lambda: emu.device.counts["SVO?"] >= polls + 2, what="two SVO? polls")
        assert client.get("/api/state").json()["fault"] is None  # an operator's switch: no drop
        on = client.put("/api/servo", json={"pzt": [1, 2, 3], "on": True})
        assert on.json()["servo_on"] == [True, True, True], on.text
        assert client.post("/api/reset").status_code == 200
        assert move(client, x_um=1.0).status_code == 200


def test_health_says_what_the_console_learned_of_the_controller(tmp_path: Path) -> None:
    with running_emulator() as emu, console(emu, tmp_path) as client:
        h = health(client)
        assert h["refusal"] == ""
        learned = h["learned"]
        assert learned["connect_s"] > 0
        assert set(learned) > {"connect_s"}, learned  # HDR?, the command list, limits ...
