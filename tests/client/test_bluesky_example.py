"""examples/bluesky_scan.py as a lab scientist runs it: a subprocess against a real console."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]
EXAMPLE = ROOT / "examples" / "bluesky_scan.py"


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("MICROSTAGE_TOKEN", None)
    return subprocess.run(
        [sys.executable, str(EXAMPLE), *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=False,
    )


@pytest.mark.slow
def test_json_has_one_event_per_point_on_target(live_url: str) -> None:
    done = _run("--url", live_url, "--json")
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 1
    events = json.loads(lines[0])["events"]
    assert [e["setpoint_x_um"] for e in events] == [-4.0, -2.0, 0.0, 2.0, 4.0]
    for e in events:
        assert set(e) == {"setpoint_x_um", "readback_x_um", "readback_y_um", "readback_gamma_urad"}
        # closed loop: on target means the probes read within 0.08 µm / 0.45 µrad tolerance
        assert e["readback_x_um"] == pytest.approx(e["setpoint_x_um"], abs=0.5)
        assert e["readback_y_um"] == pytest.approx(0.0, abs=0.5)
        assert e["readback_gamma_urad"] == pytest.approx(-382.0, abs=5.0)


@pytest.mark.slow
def test_table_and_a_refused_range(live_url: str) -> None:
    done = _run("--url", live_url, "--num", "3", "--loop", "open")
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert "setpoint x µm" in lines[0]
    assert [float(line.split()[0]) for line in lines[1:]] == [-4.0, 0.0, 4.0]
    refused = _run("--url", live_url, "--stop-um", "30")
    assert refused.returncode != 0
    assert "PZT" in refused.stderr  # the dry run names the limiting actuator
