"""Benchmark of the two-process console: does web load disturb the loop?

Starts ``microstage serve`` (stage process + web process) on loopback, then:

1. ``GET /api/state`` latency beside ``GET /api/ping`` (the cheapest route), interleaved;
2. 10 s of load: 50 websocket readers, 200 REST requests/s, a 1 MB junk body every 0.5 s,
   and a halt (then a reset) every second; reports the loop's lateness p50/p99/max
   (worst 2 s window), the share of ticks kept, halt round trips and junk refusal times;
3. kill -9 of the web process: the time until the web answers again.

    .venv/bin/python bench/bench_processes.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import websockets

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from server.web_process.testing import start_console  # noqa: E402

JUNK = b"{" + b'"x": 1,' * 150_000 + b"}"  # ~1 MB


def latency(url: str, n: int) -> dict[str, float]:
    out: dict[str, list[float]] = {"state": [], "ping": []}
    with httpx.Client(base_url=url) as c:
        for _ in range(50):
            c.get("/api/state")
        for _ in range(n):
            for name in ("state", "ping"):
                t0 = time.perf_counter()
                c.get(f"/api/{name}").raise_for_status()
                out[name].append(time.perf_counter() - t0)
    p = {f"{k}_p50_ms": float(np.percentile(v, 50) * 1e3) for k, v in out.items()}
    p |= {f"{k}_p99_ms": float(np.percentile(v, 99) * 1e3) for k, v in out.items()}
    p["ratio_p50"] = p["state_p50_ms"] / p["ping_p50_ms"]
    return p


async def ws_reader(url: str, stop: asyncio.Event, counts: list[int]) -> None:
    async with websockets.connect(url.replace("http", "ws") + "/ws", max_size=None) as ws:
        while not stop.is_set():
            try:
                await asyncio.wait_for(ws.recv(), 0.5)
                counts[0] += 1
            except TimeoutError:
                continue


async def rest_load(c: httpx.AsyncClient, stop: asyncio.Event, rate_hz: float) -> int:
    n, period, t = 0, 1.0 / rate_hz, time.perf_counter()
    while not stop.is_set():
        t += period
        await c.get("/api/state")
        n += 1
        await asyncio.sleep(max(0.0, t - time.perf_counter()))
    return n


async def junk(url: str, stop: asyncio.Event, out: list[tuple[int, float]]) -> None:
    """A 1 MB body announced, its first 64 kB sent: the time until the console answers."""
    host, port = url.removeprefix("http://").split(":")
    head = (
        f"POST /api/move HTTP/1.1\r\nHost: {host}\r\nContent-Type: application/json\r\n"
        f"Content-Length: {len(JUNK)}\r\n\r\n"
    ).encode()
    while not stop.is_set():
        reader, writer = await asyncio.open_connection(host, int(port))
        t0 = time.perf_counter()
        writer.write(head + JUNK[:65536])
        await writer.drain()
        status = await reader.readline()
        out.append((int(status.split()[1]), time.perf_counter() - t0))
        writer.close()
        await asyncio.sleep(0.5)


async def halts(c: httpx.AsyncClient, stop: asyncio.Event, out: list[float]) -> None:
    while not stop.is_set():
        await asyncio.sleep(1.0)
        t0 = time.perf_counter()
        (await c.post("/api/halt")).raise_for_status()
        out.append(time.perf_counter() - t0)
        await c.post("/api/reset")


async def stats_poll(c: httpx.AsyncClient, stop: asyncio.Event, out: list[dict[str, Any]]) -> None:
    while not stop.is_set():
        await asyncio.sleep(1.0)
        out.append((await c.get("/api/state")).json()["loop_stats"])


async def load(url: str, seconds: float) -> dict[str, Any]:
    stop = asyncio.Event()
    counts = [0]
    junk_out: list[tuple[int, float]] = []
    halt_out: list[float] = []
    stats: list[dict[str, Any]] = []
    limits = httpx.Limits(max_connections=20)
    async with httpx.AsyncClient(base_url=url, limits=limits, timeout=10) as c:
        before = (await c.get("/api/state")).json()["loop_stats"]
        tasks = [asyncio.create_task(ws_reader(url, stop, counts)) for _ in range(50)]
        rest = asyncio.create_task(rest_load(c, stop, 200.0))
        others = [
            asyncio.create_task(junk(url, stop, junk_out)),
            asyncio.create_task(halts(c, stop, halt_out)),
            asyncio.create_task(stats_poll(c, stop, stats)),
        ]
        t0 = time.perf_counter()
        await asyncio.sleep(seconds)
        stop.set()
        elapsed = time.perf_counter() - t0
        n_rest = await rest
        await asyncio.gather(*tasks, *others, return_exceptions=True)
        after = (await c.get("/api/state")).json()["loop_stats"]
    ticks = after["ticks"] - before["ticks"]
    return {
        "seconds": elapsed,
        "ticks_kept_pct": 100.0 * ticks / (elapsed * after["rate_hz"]),
        "overruns": after["overruns"] - before["overruns"],
        "lateness_p50_ms": max(s["lateness_p50_ms"] for s in stats),
        "lateness_p99_ms_worst_window": max(s["lateness_p99_ms"] for s in stats),
        "lateness_max_ms": max(s["lateness_max_ms"] for s in stats),
        "rest_requests_per_s": n_rest / elapsed,
        "ws_messages": counts[0],
        "junk_status": sorted({s for s, _ in junk_out}),
        "junk_refused_p50_ms": float(np.median([t for _, t in junk_out])) * 1e3,
        "junk_refused_max_ms": max(t for _, t in junk_out) * 1e3,
        "halt_round_trip_ms": [round(t * 1e3, 2) for t in halt_out],
    }


def web_restart(url: str) -> float:
    web_pid = httpx.get(f"{url}/api/health").json()["processes"]["web"]["pid"]
    os.kill(web_pid, signal.SIGKILL)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 30:
        try:
            body = httpx.get(f"{url}/api/health", timeout=0.5).json()
            if body["processes"]["web"]["pid"] != web_pid:
                return time.monotonic() - t0
        except (httpx.TransportError, ValueError, KeyError):
            pass
        time.sleep(0.02)
    return float("inf")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--requests", type=int, default=2000)
    args = parser.parse_args()
    proc, url = start_console()
    try:
        lat = latency(url, args.requests)
        print("GET /api/state vs /api/ping:", {k: round(v, 3) for k, v in lat.items()})
        result = asyncio.run(load(url, args.seconds))
        for k, v in result.items():
            print(f"  {k}: {round(v, 3) if isinstance(v, float) else v}")
        print(f"web kill -9 -> answering again after {web_restart(url):.2f} s")
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)


if __name__ == "__main__":
    main()
