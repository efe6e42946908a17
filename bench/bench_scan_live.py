"""Scans on the live console, wall clock, real processes; prints figures (issue 24's Targets).

1. The emulated controller (``microstage emulate`` in its own process, the console on
   ``microstage serve --stage gcs``): the 10 µm × 10 µm raster of 100 lines at 10 lines/s,
   closed loop with the feed-forward, played by the wave generator; its record read back.
   Printed: the phases' times, the record's points and rate, the RMS tracking error of the
   recorded gauges and of the probes (the console's ticks placed on the controller's clock),
   the loop's ticks and their lateness.
2. The simulated stage (``microstage serve``: its stage and web processes): the same
   raster streamed into the loop; the true and measured RMS per line (worst, median), the
   samples a late tick passed over, the loop's overruns.

Both go through ``POST /api/scans`` and ``GET /api/scans/{id}`` as a lab script would.
About 1-2 minutes; the load average is printed with the figures.

    .venv/bin/python bench/bench_scan_live.py [--lines 100] [--line-rate-hz 10] [--only sim|gcs]
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.bench_gcs_console import start_emulator, wait_for  # noqa: E402
from server.web_process.testing import free_port  # noqa: E402

CLI = [sys.executable, "-c", "import sys; from server.cli import main; sys.exit(main())"]


def start_console(port: int, data_dir: str, *stage: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [*CLI, "serve", *stage, "--port", str(port), "--no-3d", "--data-dir", data_dir],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip


def stop(proc: subprocess.Popen[Any]) -> None:
    proc.send_signal(signal.SIGTERM)
    try:
        proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()


def ready(http: httpx.Client) -> bool:
    try:
        return bool(http.get("/api/health").json()["status"] == "ok")
    except (httpx.HTTPError, ValueError, KeyError):
        return False


def run_scan(http: httpx.Client, body: dict[str, Any]) -> tuple[dict[str, Any], dict[str, float]]:
    """Start the scan, follow its phases; the scan as it ended and each phase's start (s)."""
    t0 = time.perf_counter()
    r = http.post("/api/scans", json=body)
    if r.status_code != 201:
        raise SystemExit(f"scan refused: {r.status_code} {r.text[:500]}")
    scan_id = r.json()["id"]
    phases: dict[str, float] = {"verified and accepted": time.perf_counter() - t0}
    while True:
        s = http.get(f"/api/scans/{scan_id}").json()
        phase = s["progress"].get("phase")
        if phase and phase not in phases:
            phases[phase] = time.perf_counter() - t0
        if s["status"] != "running":
            phases["ended"] = time.perf_counter() - t0
            return s, phases
        time.sleep(0.02)


TARGET_UM = 0.020  # issue 24: true RMS per line, turnarounds excluded


def per_line(scan: dict[str, Any], key: str) -> str:
    values = [ln[key] for ln in scan["lines"] if ln.get(key) is not None]
    if not values:
        return "—"
    within = sum(v <= TARGET_UM for v in values)
    return (f"worst {max(values) * 1e3:.1f} nm, median {statistics.median(values) * 1e3:.1f} nm,"
            f" {within} of {len(values)} lines within 20 nm")  # fmt: skip


def loop_stats(http: httpx.Client) -> str:
    st = http.get("/api/state").json()["loop_stats"]
    return (f"loop {st['rate_hz']:g} Hz: {st['ticks']} ticks, {st['overruns']} overruns, lateness"
            f" p50 {st['lateness_p50_ms']:.2f} ms p99 {st['lateness_p99_ms']:.2f} ms max "
            f"{st['lateness_max_ms']:.1f} ms (last window)")  # fmt: skip


def report(scan: dict[str, Any], phases: dict[str, float], http: httpx.Client) -> None:
    s = scan["summary"] or {}
    print(f"  scan {scan['id']}: {scan['status']} ({scan['method']} on {scan['stage']})"
          + (f" — {scan['message']}" if scan["message"] else ""))  # fmt: skip
    print("  phases from POST: " + ", ".join(f"{k} {v:.2f} s" for k, v in phases.items()))
    if s:

        def nm(key: str) -> str:
            return "—" if s.get(key) is None else f"{s[key] * 1e3:.1f} nm"

        print(f"  over all {s['samples']} data samples: RMS true {nm('rms_true_um')}, "
              f"measured {nm('rms_measured_um')}, gauges {nm('rms_gauge_um')}")  # fmt: skip
        print(f"  per line, true:     {per_line(scan, 'rms_true_um')}")
        print(f"  per line, measured: {per_line(scan, 'rms_measured_um')}")
        if any("rms_gauge_um" in ln for ln in scan["lines"]):
            print(f"  per line, gauges:   {per_line(scan, 'rms_gauge_um')}")
    print(f"  {loop_stats(http)}")


def controller_record(http: httpx.Client, scan_id: int) -> str:
    """The controller's record as the HDF5 file keeps it (h5py: this script, not the web)."""
    import io

    import h5py

    raw = http.get(f"/api/scans/{scan_id}/trace.h5").content
    with h5py.File(io.BytesIO(raw)) as f:
        ctl = f["controller"]
        a = dict(ctl.attrs)
        offset_ms = float(a.get("clock_offset_s", float("nan"))) * 1e3
        return (f"record: {int(a['points'])} points at {float(a['rate_hz']):.0f} Hz "
                f"(RTR {int(a['rtr_cycles'])}), wave table rate WTR {int(a['wtr_cycles'])}, "
                f"upload read back within {float(a['upload_check_um']) * 1e6:.1f} pm, "
                f"the ticks' median clock offset {offset_ms:.2f} ms")  # fmt: skip


def on_gcs(body: dict[str, Any]) -> None:
    emu_port, port = free_port(), free_port()
    emu = start_emulator(emu_port)
    with tempfile.TemporaryDirectory() as data:
        console = start_console(port, data, "--stage", "gcs", "--gcs-address",
                                f"127.0.0.1:{emu_port}")  # fmt: skip
        try:
            with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60) as http:
                wait_for(lambda: ready(http), 90, "the console on the emulator")
                scan, phases = run_scan(http, body)
                report(scan, phases, http)
                if scan["summary"] is not None:
                    print(f"  {controller_record(http, scan['id'])}")
        finally:
            stop(console)
            stop(emu)


def on_sim(body: dict[str, Any]) -> None:
    port = free_port()
    with tempfile.TemporaryDirectory() as data:
        console = start_console(port, data)
        try:
            with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60) as http:
                wait_for(lambda: ready(http), 90, "the console")
                scan, phases = run_scan(http, body)
                report(scan, phases, http)
                print(f"  samples streamed {scan['samples']}, passed over after late ticks "
                      f"{scan['skipped']}")  # fmt: skip
        finally:
            stop(console)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--lines", type=int, default=100)
    parser.add_argument("--line-rate-hz", type=float, default=10.0)
    parser.add_argument("--only", choices=["sim", "gcs"])
    args = parser.parse_args()
    body = {"pattern": "raster", "center_um": [0.52, 0.88], "gamma_urad": -382.4,
            "size_um": [10.0, 10.0], "lines": args.lines, "points_per_line": 100,
            "line_rate_hz": args.line_rate_hz, "loop": "closed", "feedforward": True}  # fmt: skip
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; raster 10 x 10 "
          f"µm, {args.lines} lines at {args.line_rate_hz:g} lines/s, closed loop with "
          "feed-forward")  # fmt: skip
    if args.only in (None, "gcs"):
        print("1. the emulated controller's wave generator (two processes + the emulator)")
        on_gcs(body)
    if args.only in (None, "sim"):
        print("2. the simulated stage, streamed into the live loop (two processes)")
        on_sim(body)
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
