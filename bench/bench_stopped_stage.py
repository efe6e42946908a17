"""The web side while the stage process is stopped (``kill -STOP``) for 5 s: do pings and
the stream keep answering, does each state-changing call answer 503 within its own deadline
without holding up the others, and how fast does a HALT reach the halt socket?

Runs ``microstage serve`` (the two processes) on the simulated stage, prints the figures and
exits non-zero if a target is missed: ``GET /api/ping`` p99 <= 50 ms and ``/ws`` frames
flowing while the stage is stopped, each call 503 within its deadline (5 s, plus 1 s of
slack for a loaded machine), a halt written to its socket within 10 ms.

    .venv/bin/python bench/bench_stopped_stage.py
"""

from __future__ import annotations

import itertools
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any

import httpx
from websockets.sync.client import connect

from server.web_process.testing import free_port

STOP_S = 5.0
CALL_DEADLINE_S = 5.0


def _serve(data_dir: str, port: int) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "server.cli", "serve", "--port", str(port), "--no-3d",
         "--data-dir", data_dir],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip


def _wait_ok(url: str, timeout_s: float = 60.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            h: dict[str, Any] = httpx.get(f"{url}/api/health", timeout=2).json()
            if h["status"] in ("ok", "halted"):
                return h
        except (httpx.TransportError, ValueError):
            pass
        time.sleep(0.05)
    raise SystemExit("the console did not come up")


def _timed(method: str, url: str, out: dict[str, Any], **kw: Any) -> None:
    t0 = time.perf_counter()
    r = httpx.request(method, url, timeout=30, **kw)
    out.update(status=r.status_code, s=time.perf_counter() - t0, detail=r.json().get("detail"))


def main() -> int:
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as data:
        proc = _serve(data, port)
        try:
            return _measure(url, _wait_ok(url))
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()


def _measure(url: str, health: dict[str, Any]) -> int:
    stage_pid = health["processes"]["stage"]["pid"]
    pings: list[tuple[float, float]] = []  # (time, latency)
    frames: list[tuple[float, str]] = []
    stop = threading.Event()

    def ping() -> None:
        with httpx.Client(timeout=5) as c:
            while not stop.is_set():
                t0 = time.perf_counter()
                c.get(f"{url}/api/ping")
                pings.append((t0, time.perf_counter() - t0))
                time.sleep(0.01)

    def stream() -> None:
        with connect(url.replace("http", "ws", 1) + "/ws", open_timeout=10) as ws:
            while not stop.is_set():
                try:
                    kind = json.loads(ws.recv(timeout=1.0))["type"]
                except TimeoutError:
                    kind = "silence"
                frames.append((time.perf_counter(), kind))

    workers = [threading.Thread(target=f, daemon=True) for f in (ping, stream)]
    for w in workers:
        w.start()
    time.sleep(1.0)
    move: dict[str, Any] = {}
    mode: dict[str, Any] = {}
    halt: dict[str, Any] = {}
    pose = {"x_um": 1.0, "y_um": 0.0, "gamma_urad": -300.0}
    t_stop = time.perf_counter()
    os.kill(stage_pid, signal.SIGSTOP)
    try:
        time.sleep(1.5)  # the stream has gone silent: the link is down, or about to be
        calls = [
            threading.Thread(target=_timed, args=("POST", f"{url}/api/move", move),
                             kwargs={"json": pose}),
            threading.Thread(target=_timed, args=("PUT", f"{url}/api/loop", mode),
                             kwargs={"json": {"mode": "closed"}}),
            threading.Thread(target=_timed, args=("POST", f"{url}/api/halt", halt),
                             kwargs={"headers": {"X-Client": "another-client"}}),
        ]  # fmt: skip
        for c in calls:
            c.start()
            time.sleep(0.05)
        time.sleep(max(0.0, STOP_S - (time.perf_counter() - t_stop)))
    finally:
        os.kill(stage_pid, signal.SIGCONT)
    t_cont = time.perf_counter()
    for c in calls:
        c.join(timeout=30)
    back = _wait_ok(url)
    stop.set()
    for w in workers:
        w.join(timeout=5)
    during = sorted(lat for t, lat in pings if t_stop <= t <= t_cont)
    p99 = during[int(0.99 * (len(during) - 1))] * 1e3
    ws_during = [t for t, kind in frames if t_stop <= t <= t_cont and kind != "silence"]
    gaps = [b - a for a, b in itertools.pairwise(ws_during)]
    sent = re.search(r"sent in ([0-9.]+) ms", str(halt.get("detail")))
    sent_ms = float(sent.group(1)) if sent else float("nan")
    print(f"stage process stopped for {t_cont - t_stop:.2f} s (pid {stage_pid})")
    print(
        f"GET /api/ping while stopped: n {len(during)}, p50 "
        f"{statistics.median(during) * 1e3:.2f} ms, p99 {p99:.2f} ms, max {during[-1] * 1e3:.2f} ms"
    )
    print(
        f"/ws while stopped: {len(ws_during)} frames, {len(ws_during) / (t_cont - t_stop):.1f}/s,"
        f" longest gap {max(gaps, default=float('nan')):.3f} s "
        f"(kinds: {sorted({k for t, k in frames if t_stop <= t <= t_cont})})"
    )
    for name, r in (("POST /api/move", move), ("PUT /api/loop", mode), ("POST /api/halt", halt)):
        print(
            f"{name}: {r.get('status')} after {r.get('s', float('nan')):.3f} s: {r.get('detail')}"
        )
    print(f"halt written to the halt socket {sent_ms:.2f} ms after the request reached it")
    print(f"after SIGCONT: health {back['status']} (the halt sent while stopped was applied)")
    ok = (
        p99 <= 50.0 and len(ws_during) > 10 * STOP_S
        and move.get("status") == 503 and move["s"] <= CALL_DEADLINE_S + 1.0
        and mode.get("status") == 503 and mode["s"] <= CALL_DEADLINE_S + 1.0
        and sent_ms <= 10.0 and back["status"] == "halted"
    )  # fmt: skip
    print("targets met" if ok else "TARGET MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
