"""The whole console on the emulated controller, as a user runs it: two processes,
``microstage emulate`` and ``microstage serve --stage gcs``; prints figures.

1. Tables II/III: a random-points run (``POST /api/runs``, open and closed loop) beside
   the paper's Table III;
2. each injected fault (typed on the emulator's standard input, as an operator would)
   to ``/api/health`` leaving "ok", with the default 2 s GCS timeout; then the
   reconnect (where the link was lost) and the reset back to "ok";
3. the emulator killed and restarted: the loss reported, then the reconnect.

Bounded in time (about a minute).

    .venv/bin/python bench/bench_gcs_console.py [--n 11] [--seed 1]
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from server.web_process.testing import free_port  # noqa: E402

CLI = [sys.executable, "-c", "import sys; from server.cli import main; sys.exit(main())"]
FAULTS = ("EMU DROP 1", "EMU DISCONNECT 1", "EMU ERROR 302", "EMU NAN 5", "EMU FREEZE 4")


def start_emulator(port: int) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [*CLI, "emulate", "--port", str(port)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    assert proc.stdout is not None
    if "listening" not in proc.stdout.readline():
        raise SystemExit("the emulator did not start")
    return proc


def start_console(emu_port: int, port: int, data_dir: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [*CLI, "serve", "--stage", "gcs", "--gcs-address", f"127.0.0.1:{emu_port}",
         "--port", str(port), "--no-3d", "--data-dir", data_dir],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip


def wait_for(cond: Callable[[], bool], timeout_s: float, what: str) -> float:
    t0 = time.perf_counter()
    while not cond():
        if time.perf_counter() - t0 > timeout_s:
            raise SystemExit(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.01)
    return time.perf_counter() - t0


def health(http: httpx.Client) -> dict[str, Any]:
    try:
        body: dict[str, Any] = http.get("/api/health").json()
    except httpx.HTTPError:
        return {"status": "unreachable"}
    return body


def tables(http: httpx.Client, n: int, seed: int) -> None:
    run_id = http.post("/api/runs", json={"n": n, "seed": seed, "loop": "both"}).json()["id"]
    took = wait_for(
        lambda: http.get(f"/api/runs/{run_id}").json()["status"] != "running", 600, "the run"
    )
    run = http.get(f"/api/runs/{run_id}").json()
    print(f"1. Tables II/III: {n} points, seed {seed}, {run['status']} in {took:.1f} s")
    print(f"   {'mean |error|':14s} {'x µm':>8} {'y µm':>8} {'γ µrad':>8}   paper x, y, γ")
    for mode in ("open", "closed"):
        # From the points: the run's own means need the true pose, which hardware lacks.
        errors = [p["abs_error"] for p in run["points"] if p["loop"] == mode and p["abs_error"]]
        ours = {k: sum(e[k] for e in errors) / len(errors) for k in ("x_um", "y_um", "gamma_urad")}
        paper = run["paper_mean_abs_error"][mode]
        print(
            f"   {mode + ' loop':14s} {ours['x_um']:8.3f} {ours['y_um']:8.3f} "
            f"{ours['gamma_urad']:8.2f}   {paper['x_um']:.3f}, {paper['y_um']:.3f}, "
            f"{paper['gamma_urad']:.2f}"
        )


def recover(http: httpx.Client) -> float:
    """Back on the link (halted or faulted), then a reset: the time to "ok" again."""
    t0 = time.perf_counter()
    wait_for(lambda: health(http)["status"] in ("halted", "fault"), 20, "the reconnect")
    took = time.perf_counter() - t0
    http.post("/api/reset")
    wait_for(lambda: health(http)["status"] == "ok", 5, "ok after the reset")
    return took


def faults(http: httpx.Client, emu: subprocess.Popen[str]) -> None:
    print("2. injected faults -> /api/health leaves ok (GCS timeout 2 s)")
    assert emu.stdin is not None
    for fault in FAULTS:
        http.put("/api/loop", json={"mode": "closed"})
        move = {"x_um": 0.0, "y_um": 0.0, "gamma_urad": -300.0, "wait": True, "timeout_s": 5}
        http.post("/api/move", json=move)
        wait_for(lambda: health(http)["status"] == "ok", 5, "ok before the fault")
        emu.stdin.write(fault + "\n")
        emu.stdin.flush()
        if fault == "EMU ERROR 302":  # shows at the next set command: send one
            http.post("/api/move", json={**move, "gamma_urad": -310.0, "wait": False})
        took = wait_for(lambda: health(http)["status"] != "ok", 10, f"the reaction to {fault}")
        h = health(http)
        print(f"   {fault:18s} -> {h['status']:12s} after {took * 1e3:7.1f} ms  "
              f"({(h['reason'] or '')[:70]})")  # fmt: skip
        emu.stdin.write("EMU CLEAR\n")
        emu.stdin.flush()
        if h["status"] == "disconnected":
            print(f"   {'':18s}    reconnected {recover(http):.3f} s later, then reset to ok")
        else:
            http.post("/api/reset")
            wait_for(lambda: health(http)["status"] == "ok", 5, "ok after the reset")


def restart(http: httpx.Client, emu: subprocess.Popen[str], emu_port: int) -> None:
    print("3. the emulator killed and restarted")
    emu.send_signal(signal.SIGTERM)
    t0 = time.perf_counter()
    took = wait_for(lambda: health(http)["status"] != "ok", 10, "the loss")
    print(f"   lost link reported after {took * 1e3:.1f} ms ({health(http)['status']})")
    emu.communicate(timeout=10)
    emu2 = start_emulator(emu_port)
    back = recover(http)
    print(f"   reconnected {back:.3f} s after the restart (backoff up to 5 s), "
          f"{time.perf_counter() - t0:.1f} s after the kill; reset to ok")  # fmt: skip
    emu2.send_signal(signal.SIGTERM)
    emu2.communicate(timeout=10)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=11)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    emu_port, port = free_port(), free_port()
    emu = start_emulator(emu_port)
    console = start_console(emu_port, port, tempfile.mkdtemp(prefix="microstage-bench-gcs-"))
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10) as http:
            wait_for(lambda: health(http)["status"] == "ok", 60, "the console")
            print(f"console on {health(http)['identity']}")
            tables(http, args.n, args.seed)
            faults(http, emu)
            restart(http, emu, emu_port)
    finally:
        console.send_signal(signal.SIGTERM)
        console.wait(timeout=20)
        if emu.poll() is None:
            emu.kill()


if __name__ == "__main__":
    main()
