"""Scans from Python: the typed client (sync and async), the ophyd-async flyer under a
RunEngine, and examples/bluesky_fly_scan.py as a lab scientist runs it."""

from __future__ import annotations

import asyncio
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import bluesky.plan_stubs as bps
import bluesky.plans as bp
import pytest
from bluesky import RunEngine
from bluesky.run_engine import call_in_bluesky_event_loop
from bluesky.utils import FailedStatus
from ophyd_async.core import init_devices

from server.client import AsyncClient, Client, ScanRefusedError, ScanRequest
from server.client.ophyd import MicrostageFlyer

ROOT = Path(__file__).parents[2]
EXAMPLE = ROOT / "examples" / "bluesky_fly_scan.py"
SHORT = ScanRequest(lines=3, points_per_line=30, line_rate_hz=10.0)


def test_the_client_verifies_runs_and_reads_a_scan(client: Client) -> None:
    checked = client.verify_scan(SHORT)
    assert checked.ok
    assert checked.plan["method"] == "stream"
    scan = client.run_scan(SHORT, timeout_s=120)
    assert scan.status == "completed", scan.message
    assert [line.line for line in scan.lines] == [0, 1, 2]
    assert scan.rms_measured_um is not None
    assert all(line.rms_true_um is not None for line in scan.lines)  # the simulator knows
    assert client.scans()[0].id == scan.id
    assert client.scan_csv(scan.id).startswith("scan_id,t_s,")
    assert client.scan_trace(scan.id)[:8] == b"\x89HDF\r\n\x1a\n"


def test_a_refused_path_raises_with_its_limits_and_time_scale(client: Client) -> None:
    fast = ScanRequest(lines=100, line_rate_hz=2000.0)
    assert not client.verify_scan(fast).ok
    with pytest.raises(ScanRefusedError) as refused:
        client.start_scan(fast)
    err = refused.value
    assert err.status_code == 409
    assert err.time_scale is not None
    assert err.time_scale > 10
    assert {v.limit for v in err.scan_violations} >= {"pzt_velocity", "follow"}
    assert any(v.element == "PZT1" for v in err.scan_violations)
    with pytest.raises(ValueError, match="center_um\\[0\\] must be finite"):
        client.verify_scan(ScanRequest(center_um=(math.nan, 0.0), line_rate_hz=10.0))


def test_the_async_client_follows_a_scan(live_url: str) -> None:
    async def scenario() -> Any:
        async with AsyncClient(live_url, client_name="pytest-async") as c:
            return await c.run_scan(SHORT, timeout_s=120)

    scan = asyncio.run(scenario())
    assert scan.status == "completed", scan.message
    assert len(scan.lines) == 3


def test_the_flyer_prepares_kicks_off_completes_and_collects_a_line_per_event(
    live_url: str,
) -> None:
    engine = RunEngine({}, context_managers=[])
    docs: list[tuple[str, dict[str, Any]]] = []
    engine.subscribe(lambda name, doc: docs.append((name, doc)))
    with init_devices():
        flyer = MicrostageFlyer(live_url, name="scan")
    try:
        engine(bps.prepare(flyer, SHORT, wait=True))
        engine(bp.fly([flyer], stream_name="lines", collect=True))
        with pytest.raises(FailedStatus):  # prepare verifies: a refused path fails its status
            engine(bps.prepare(flyer, ScanRequest(lines=100, line_rate_hz=2000.0), wait=True))
    finally:
        call_in_bluesky_event_loop(flyer.close())
    pages = [doc for name, doc in docs if name == "event_page"]
    assert len(pages) == 1
    data = pages[0]["data"]
    assert data["scan-line"] == [0, 1, 2]
    assert all(v > 0 for v in data["scan-rms_measured_um"])
    assert flyer.scan is not None
    assert data["scan-rms_true_um"] == [line.rms_true_um for line in flyer.scan.lines]
    descriptor = next(doc for name, doc in docs if name == "descriptor")
    assert descriptor["data_keys"]["scan-rms_measured_um"]["units"] == "um"


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("MICROSTAGE_TOKEN", None)
    return subprocess.run(
        [sys.executable, str(EXAMPLE), *args],
        capture_output=True, text=True, env=env, timeout=180, check=False,
    )  # fmt: skip


@pytest.mark.slow
def test_the_fly_scan_example_prints_its_scan_as_json(live_url: str) -> None:
    done = _run("--url", live_url, "--json", "--lines", "4", "--points-per-line", "40")
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 1
    out = json.loads(lines[0])
    assert {"scan_id", "lines", "rms_measured_um"} <= set(out)
    assert out["lines"] == 4
    assert out["rms_measured_um"] > 0
    assert [e["line"] for e in out["events"]] == [0, 1, 2, 3]
    with Client(live_url) as c:
        assert c.scan(out["scan_id"]).status == "completed"


@pytest.mark.slow
def test_the_fly_scan_example_says_why_a_path_is_refused(live_url: str) -> None:
    done = _run("--url", live_url, "--lines", "100", "--line-rate-hz", "2000")
    assert done.returncode == 1
    assert "PZT1 slew" in done.stderr
    assert "times slower" in done.stderr
