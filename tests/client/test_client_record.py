"""The client passes ``controller_record`` and reads a move's trace: refused with 409 on
the simulated stage, served on a GCS console (a real uvicorn and the emulator over TCP)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest

from server.client import Client, NotFoundError, RefusedError
from server.common.settings import Settings
from server.in_process import create_app
from server.web_process.testing import serve_in_thread
from tests.gcs.fixtures import running_emulator


def test_the_simulated_stage_refuses_and_a_plain_trace_has_no_controller_block(
    client: Client,
) -> None:
    with pytest.raises(RefusedError) as info:
        client.move(1.0, 0.0, -300.0, controller_record=True)
    assert info.value.status_code == 409
    assert "no controller recorder" in str(info.value)
    moved = client.move(1.0, 0.0, -300.0)
    trace = client.move_trace(moved.move_id)
    assert trace["move_id"] == moved.move_id
    assert len(trace["columns"]["t_s"]) > 1
    assert "controller" not in trace
    with pytest.raises(NotFoundError):
        client.move_trace(moved.move_id + 1000)
    with pytest.raises(ValueError, match="positive"):
        client.move_trace(0)


@pytest.mark.slow
def test_a_gcs_console_serves_the_controllers_record_to_the_client(tmp_path: Path) -> None:
    with running_emulator() as emu:
        settings = Settings(
            stage="gcs", stage_options={"address": f"127.0.0.1:{emu.port}"}, data_dir=tmp_path,
            view3d=False, realtime=False, loop_hz=250,
        )  # fmt: skip
        with serve_in_thread(create_app(settings)) as url, Client(url) as client:
            moved = client.move(2.0, 1.0, -350.0, controller_record=True)
            deadline = time.monotonic() + 10.0
            block: dict[str, Any] = {}
            while time.monotonic() < deadline:
                block = client.move_trace(moved.move_id)["controller"]
                assert block["error"] is None
                if block["complete"]:
                    break
                time.sleep(0.05)
            assert block["complete"], block["state"]
            assert block["rate_hz"] == pytest.approx(10_000.0)
            assert len(block["columns"]["gauge_1_um"]) == block["points"] > 100
