"""Benchmarks of the backend on loopback; prints figures.

1. ``GET /api/state`` latency p50/p99 beside a bare FastAPI endpoint served by the same
   process, requests interleaved (target: ours at most 1.5x the bare one);
2. control-loop lateness p99 at 1 kHz while 20 websocket clients stream and REST serves
   100 requests/s (target: at most 1 ms);
3. the round trip of a 10 µm move with ``wait``, open and closed loop.

The server runs in a subprocess (``--serve``), as ``microstage serve`` would, so the
client's work does not share its interpreter lock. Bounded in time (about 40 s).

    .venv/bin/python bench/bench_api.py [--seconds 10] [--requests 2000]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import websockets

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def serve(port: int, data_dir: str) -> None:
    """The console's app plus one bare endpoint, under uvicorn (run in the subprocess)."""
    import uvicorn

    from server.common.settings import Settings
    from server.in_process import create_app

    app = create_app(Settings(port=port, data_dir=Path(data_dir), view3d=False))

    @app.get("/bench/bare")
    async def bare() -> dict[str, str]:
        return {"status": "ok"}

    # The page mount must stay last: move the new route in front of it.
    app.router.routes.insert(0, app.router.routes.pop())
    uvicorn.run(app, host="127.0.0.1", port=port, log_level="warning")


def start_server() -> tuple[subprocess.Popen[bytes], str]:
    from server.web_process.testing import free_port

    port = free_port()
    data_dir = tempfile.mkdtemp(prefix="microstage-bench-")
    proc = subprocess.Popen([sys.executable, __file__, "--serve", str(port), data_dir])
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{url}/api/health", timeout=1).is_success:
                return proc, url
        except httpx.TransportError:
            time.sleep(0.1)
    proc.kill()
    raise RuntimeError("server did not start")


def latency(url: str, n: int) -> dict[str, float]:
    """Sequential keep-alive GETs, ours and bare interleaved so both see the same load."""
    ours: list[float] = []
    bare: list[float] = []
    with httpx.Client(base_url=url) as client:
        for _ in range(50):  # warm up
            client.get("/api/state")
            client.get("/bench/bare")
        for _ in range(n):
            for path, out in (("/api/state", ours), ("/bench/bare", bare)):
                t0 = time.perf_counter()
                client.get(path).raise_for_status()
                out.append(time.perf_counter() - t0)
    a, b = np.array(ours) * 1e3, np.array(bare) * 1e3
    return {
        "state_p50_ms": float(np.percentile(a, 50)),
        "state_p99_ms": float(np.percentile(a, 99)),
        "bare_p50_ms": float(np.percentile(b, 50)),
        "bare_p99_ms": float(np.percentile(b, 99)),
    }


async def _ws_client(url: str, stop: asyncio.Event, counts: list[int], i: int) -> None:
    async with websockets.connect(url.replace("http", "ws") + "/ws") as ws:
        while not stop.is_set():
            try:
                await asyncio.wait_for(ws.recv(), timeout=0.5)
                counts[i] += 1
            except TimeoutError:
                continue


async def _rest_load(url: str, stop: asyncio.Event, rate_hz: float, sent: list[int]) -> None:
    """100 requests/s on fixed deadlines: mostly state reads, some checks and jogs."""
    async with httpx.AsyncClient(base_url=url) as client:
        await client.post("/api/move", json={"x_um": 0.0, "y_um": 0.0, "gamma_urad": -382.0})
        deadline = time.perf_counter()
        k = 0
        while not stop.is_set():
            deadline += 1.0 / rate_hz
            await asyncio.sleep(max(0.0, deadline - time.perf_counter()))
            if k % 10 == 5:
                step = 0.1 if (k // 10) % 2 == 0 else -0.1
                await client.post("/api/jog", json={"axis": "x", "step": step})
            elif k % 10 == 7:
                pose = {"x_um": 1.0, "y_um": 1.0, "gamma_urad": -382.0}
                await client.post("/api/check", json=pose)
            else:
                await client.get("/api/state")
            sent[0] += 1
            k += 1


async def _sample_stats(url: str, stop: asyncio.Event, out: list[dict[str, Any]]) -> None:
    async with httpx.AsyncClient(base_url=url) as client:
        while not stop.is_set():
            await asyncio.sleep(1.0)
            out.append((await client.get("/api/state")).json()["loop_stats"])


async def loaded_loop(url: str, seconds: float, n_ws: int = 20) -> dict[str, Any]:
    stop = asyncio.Event()
    counts = [0] * n_ws
    sent = [0]
    samples: list[dict[str, Any]] = []
    async with httpx.AsyncClient(base_url=url) as c:
        before = (await c.get("/api/state")).json()["loop_stats"]
    tasks = [asyncio.create_task(_ws_client(url, stop, counts, i)) for i in range(n_ws)]
    tasks.append(asyncio.create_task(_rest_load(url, stop, 100.0, sent)))
    tasks.append(asyncio.create_task(_sample_stats(url, stop, samples)))
    await asyncio.sleep(seconds)
    stop.set()
    await asyncio.gather(*tasks)
    after = samples[-1]
    p99s = [s["lateness_p99_ms"] for s in samples[2:]]  # windows filled under load only
    return {
        "seconds": seconds,
        "ws_clients": n_ws,
        "ws_msgs_per_client_per_s": statistics.mean(counts) / seconds,
        "rest_req_per_s": sent[0] / seconds,
        "lateness_p99_ms_worst_window": max(p99s),
        "lateness_p99_ms_median_window": statistics.median(p99s),
        "lateness_max_ms": max(s["lateness_max_ms"] for s in samples[2:]),
        "tick_p99_ms": statistics.median(s["tick_p99_ms"] for s in samples[2:]),
        "overruns": after["overruns"] - before["overruns"],
        "ticks": after["ticks"] - before["ticks"],
    }


def move_round_trip(url: str, repeats: int = 10) -> dict[str, dict[str, float]]:
    """Alternate between two poses 10 µm apart in x, waiting on target each time."""
    out: dict[str, dict[str, float]] = {}
    with httpx.Client(base_url=url, timeout=30) as client:
        for mode in ("open", "closed"):
            client.put("/api/loop", json={"mode": mode})
            times = []
            for i in range(repeats + 1):
                x = -5.0 if i % 2 == 0 else 5.0
                body = {"x_um": x, "y_um": 0.0, "gamma_urad": -382.0, "wait": True}
                t0 = time.perf_counter()
                client.post("/api/move", json=body).raise_for_status()
                if i > 0:  # the first move starts from wherever the stage was
                    times.append(time.perf_counter() - t0)
            ms = np.array(times) * 1e3
            out[mode] = {"median_ms": float(np.median(ms)), "max_ms": float(ms.max())}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description="backend benchmarks on loopback")
    parser.add_argument("--seconds", type=float, default=10.0, help="duration of the load test")
    parser.add_argument("--requests", type=int, default=2000, help="latency samples per path")
    parser.add_argument("--serve", nargs=2, metavar=("PORT", "DATA_DIR"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve:
        serve(int(args.serve[0]), args.serve[1])
        return
    proc, url = start_server()
    try:
        lat = latency(url, args.requests)
        load = asyncio.run(loaded_loop(url, args.seconds))
        trip = move_round_trip(url)
    finally:
        proc.terminate()
        proc.wait(timeout=15)
    ratio = lat["state_p50_ms"] / lat["bare_p50_ms"]
    print("GET /api/state vs a bare endpoint, same server, loopback, keep-alive:")
    print(
        f"  /api/state p50 {lat['state_p50_ms']:.3f} ms  p99 {lat['state_p99_ms']:.3f} ms"
        f" | bare p50 {lat['bare_p50_ms']:.3f} ms  p99 {lat['bare_p99_ms']:.3f} ms"
        f" | ratio p50 {ratio:.2f} (target <= 1.5)"
    )
    print(
        f"loop at 1 kHz under load ({load['ws_clients']} websocket clients at "
        f"{load['ws_msgs_per_client_per_s']:.1f} msg/s each,"
        f" {load['rest_req_per_s']:.0f} REST req/s,"
        f" {load['seconds']:g} s):"
    )
    print(
        f"  lateness p99 {load['lateness_p99_ms_median_window']:.3f} ms (median 2 s window),"
        f" {load['lateness_p99_ms_worst_window']:.3f} ms (worst window), target <= 1 ms;"
        f" max {load['lateness_max_ms']:.3f} ms; tick p99 {load['tick_p99_ms']:.3f} ms;"
        f" overruns {load['overruns']} of {load['ticks']} ticks"
    )
    for mode, t in trip.items():
        print(
            f"10 µm move with wait, {mode} loop: median {t['median_ms']:.1f} ms,"
            f" max {t['max_ms']:.1f} ms"
        )
    print(json.dumps({"latency": lat, "loop_under_load": load, "move_round_trip": trip}))


if __name__ == "__main__":
    main()
