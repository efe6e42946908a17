"""The IOC's figures, on the real processes (``microstage serve --epics-prefix``), loopback only.

- the monitor update rate of ``PREFIX:X.RBV``;
- the time from a ``.VAL`` put to ``.DMOV`` 1 (the put's callback) for a 1 µm move, open and
  closed loop;
- the loop's lateness (``/api/state``) with 0, 10, 50 and 100 Channel Access clients, each
  with a 10 Hz monitor.

Usage: ``.venv/bin/python bench/bench_epics.py [--seconds 10]``. Every socket is on 127.0.0.1.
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
from typing import Any

import httpx
from caproto.threading.client import Context

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from server.web_process.testing import free_port
from tests.epics.conftest import ca_environment

PREFIX = "BENCH:"


def _pv(context: Context, name: str) -> Any:
    (channel,) = context.get_pvs(PREFIX + name, timeout=5.0)
    channel.wait_for_connection(timeout=10.0)
    return channel


def monitor_rate_hz(context: Context, seconds: float) -> float:
    stamps: list[float] = []

    def on(sub: Any, response: Any) -> None:
        stamps.append(time.monotonic())

    sub = _pv(context, "X.RBV").subscribe()
    sub.add_callback(on)
    time.sleep(seconds)
    sub.clear()
    return (len(stamps) - 1) / (stamps[-1] - stamps[0])


def put_to_dmov_ms(context: Context, url: str, mode: str, n: int) -> list[float]:
    _pv(context, "LOOP").write([1 if mode == "closed" else 0], wait=True, timeout=5.0)
    x = _pv(context, "X")
    times = []
    for i in range(n):
        target = 3.0 + (1.0 if i % 2 else 0.0)
        t0 = time.perf_counter()
        x.write([target], wait=True, timeout=10.0)
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def lateness(url: str) -> tuple[float, float]:
    stats = httpx.get(f"{url}/api/state", timeout=5).json()["loop_stats"]
    return stats["lateness_p99_ms"], stats["lateness_max_ms"]


def clients_with_monitors(n: int) -> list[tuple[Context, Any, list[float]]]:
    """``n`` clients, each its own circuit, each with a 10 Hz view of X.RBV (10 Hz posts)."""
    held = []
    for _ in range(n):
        context = Context()
        seen: list[float] = []

        def on(sub: Any, response: Any, seen: list[float] = seen) -> None:
            seen.append(time.monotonic())

        sub = _pv(context, "X.RBV").subscribe()
        sub.add_callback(on)
        held.append((context, on, seen))
    return held


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    os.environ.update(ca_environment())
    port = free_port()
    data = tempfile.mkdtemp(prefix="bench-epics-")
    proc = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "serve", "--port", str(port), "--no-3d",
         "--data-dir", data, "--epics-prefix", PREFIX],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    context = Context()
    try:
        deadline = time.monotonic() + 90
        while True:
            try:
                if httpx.get(f"{url}/api/health", timeout=2).json()["status"] == "ok":
                    break
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline, "the console did not come up"
            time.sleep(0.2)
        _pv(context, "X.RBV")
        print(f"monitor rate of X.RBV: {monitor_rate_hz(context, args.seconds):.1f} Hz")
        _pv(context, "GAMMA").write([-380.0], wait=True, timeout=10.0)
        for mode in ("open", "closed"):
            ms = put_to_dmov_ms(context, url, mode, 20)
            print(f"1 µm move, {mode} loop: VAL put to DMOV 1 median {statistics.median(ms):.1f}"
                  f" ms, max {max(ms):.1f} ms (n={len(ms)})")  # fmt: skip
        for n in (0, 10, 50, 100):
            held = clients_with_monitors(n)
            time.sleep(args.seconds)
            p99, worst = lateness(url)
            rates = [len(s) / args.seconds for _, _, s in held]
            low = min(rates) if rates else float("nan")
            print(f"{n:3d} CA clients with monitors: loop lateness p99 {p99:.3f} ms, "
                  f"max {worst:.2f} ms; slowest client {low:.1f} updates/s")  # fmt: skip
            for c, _, _ in held:
                c.disconnect()
    finally:
        context.disconnect()
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
