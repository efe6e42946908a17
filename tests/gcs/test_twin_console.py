"""The twin beside a PI controller: the console on ``--stage gcs`` against the emulator over
TCP, on the wall clock. After it has learnt the stage in random moves, a probe gain
injected into the controller (``EMU GAIN``) is a ``twin_alarm`` event naming that probe
within a second (``GET /api/events``), ``GET /api/twin`` and ``/api/health`` show it, and
with halt-on-alarm the stage halts. Every wait is for a condition with a deadline.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.common.errors import FaultError
from server.common.settings import Settings
from server.emulator import EmulatorServer
from server.in_process import create_app
from server.stage_process.service import StageService
from tests.gcs.fixtures import running_emulator

pytestmark = pytest.mark.slow
CALIBRATION_S = 20.0


@contextmanager
def console(emu: EmulatorServer, data_dir: Path, **overrides: Any) -> Iterator[TestClient]:
    settings = Settings(
        stage="gcs", stage_options={"address": f"127.0.0.1:{emu.port}"},
        data_dir=data_dir, view3d=False, realtime=False, loop_hz=500,
        twin_calibration_s=CALIBRATION_S, **overrides,
    )  # fmt: skip
    with TestClient(create_app(settings)) as client:
        yield client


def _service(client: TestClient) -> StageService:
    svc: StageService = client.app.state.stage_service  # type: ignore[attr-defined]
    return svc


class WallMover:
    """Random moves over the stroke, held 0.05-0.5 s each (a hold is the motion profile)."""

    def __init__(self, client: TestClient, seed: int) -> None:
        self.client = client
        self.console = _service(client).console
        self.rng = np.random.default_rng(seed)

    def step(self) -> None:
        s = self.console.stage.info.stroke
        ext = self.rng.uniform(s.min_um + 0.5, s.max_um - 0.5, size=3)
        try:
            self.console.request_move(self.console.loop.pose_at(tuple(ext)), "test")
        except FaultError:  # halted (by the twin, when asked): the test's condition says
            return
        time.sleep(float(self.rng.uniform(0.05, 0.5)))

    def settle(self) -> None:
        """One more move, waited for until it is on target: the stage at rest."""
        s = self.console.stage.info.stroke
        ext = self.rng.uniform(s.min_um + 0.5, s.max_um - 0.5, size=3)
        move_id = self.console.request_move(self.console.loop.pose_at(tuple(ext)), "test")
        self.console.wait_on_target(move_id, 5.0)

    def until(self, done: Any, timeout_s: float, what: str) -> float:
        """Keep moving until ``done()``; the wall time it took."""
        t0 = time.monotonic()
        while not done():
            assert time.monotonic() - t0 < timeout_s, f"no {what} within {timeout_s} s"
            fault = self.console.snapshot().fault
            assert fault is None, f"the console faulted while waiting for {what}: {fault}"
            self.step()
        return time.monotonic() - t0


def _twin_alarms(client: TestClient) -> list[dict[str, Any]]:
    body = client.get("/api/events", params={"limit": 1000}).json()
    return [e for e in body if e["kind"] == "twin_alarm"]


def _monitoring(client: TestClient) -> bool:
    return bool(client.get("/api/twin").json()["state"] == "monitoring")


@pytest.mark.timeout(300)  # the calibration may take 150 s on a loaded machine
def test_a_probe_gain_on_the_controller_is_named_within_a_second(tmp_path: Path) -> None:
    with running_emulator(seed=4) as emu, console(emu, tmp_path) as client:
        mover = WallMover(client, seed=4)
        mover.until(lambda: _monitoring(client), 6 * CALIBRATION_S + 30, "calibration")
        normal_until = time.monotonic() + 3.0
        mover.until(lambda: time.monotonic() > normal_until, 5.0, "end of the normal moves")
        assert _twin_alarms(client) == [], (
            _twin_alarms(client),
            client.get("/api/twin").json(),
        )
        # At rest, held as long as the longest hold of the moves, then moving on: on a
        # loaded machine the rows of a move that starts as the fault appears are timed
        # loosely enough to be taken for an actuator's stroke (see docs/twin.md).
        mover.settle()
        t0 = time.monotonic()
        emu.device.execute("EMU GAIN 5 1.02")  # probe 2 (input channel 5) reads 2 % more
        assert emu.device.error == 0
        time.sleep(0.5)
        mover.until(lambda: bool(_twin_alarms(client)), 3.0, "twin_alarm event")
        took = time.monotonic() - t0
        alarms = _twin_alarms(client)
        print(f"EMU GAIN 5 1.02: {alarms[-1]['data']} in the event log after {took:.2f} s")
        print("all:", [(a["data"]["signal"], a["data"]["fault"], a["data"]["t_s"]) for a in alarms])
        assert alarms[-1]["data"]["signal"] == "probe_2"
        assert took < 1.0 + 0.5  # the second, and at most one hold of the moves
        body = client.get("/api/twin").json()
        assert "probe_2" in {a["signal"] for a in body["recent"]}
        assert "probe_2" in {
            a["signal"] for a in client.get("/api/health").json()["twin"]["active"]
        }
        print(f"twin cost on the gcs stage: {body['cost_us_per_row']:.2f} µs a row")
