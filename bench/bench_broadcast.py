"""Benchmark of the ``/ws`` broadcast under REST load: what each stream client costs the web
process, and whether pings stay fast beside them.

Starts ``microstage serve --no-3d`` on a free loopback port, then for ``--seconds``: ``--clients``
websocket readers on ``/ws`` (the stream runs at the console's ``--ws-hz``, 30 Hz by
default) and ``--rate`` REST requests/s, alternately ``GET /api/state`` and ``GET /api/ping``,
dispatched on a fixed schedule over a pool of keep-alive connections. It reports the ping's
p50/p99/max (from the request's write to its whole answer), REST answers/s, frames per client
per second (min/median), the CPU % of the web process, the stage process and this load
generator (``/proc/<pid>/stat``), and the stage loop's worst lateness p99 over the run.
``--junk`` also posts a 1 MB body every 0.5 s (and one of 50 MB) with httpx and counts the
413s against closed connections (httpx's time includes sending the whole body), and the
same bodies from a raw socket that reads while it sends (``raw_413_*``: headers to the
answer's status line, the server's own answer time). ``--curve`` sweeps the clients
(``--curve-clients``) at the fixed rate and prints clients against web CPU and ping p99.

The load generator is one asyncio process (uvloop when installed; raw HTTP/1.1 on streams
for REST, the ``websockets`` client for ``/ws``) and it shares the machine's cores with the
console: its own CPU is printed beside every figure, and the load average should be too.

    PYTHONPATH=$PWD .venv/bin/python bench/bench_broadcast.py --clients 200 --rate 500
    PYTHONPATH=$PWD .venv/bin/python bench/bench_broadcast.py --curve --rate 500 --seconds 8
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import os
import resource
import signal
import statistics
import subprocess
import sys
import time
from collections.abc import Coroutine
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from websockets.asyncio.client import connect

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from server.web_process.testing import start_console  # noqa: E402

_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")
_REST_CONNECTIONS = 32
_JUNK_MB = b"{" + b'"x": 1,' * 150_000 + b"}"  # ~1 MB, well over the 64 kB limit


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of ``pid`` (fields 14 and 15 of ``/proc/<pid>/stat``)."""
    text = Path(f"/proc/{pid}/stat").read_text()
    fields = text[text.rindex(")") + 2 :].split()  # the name may hold spaces: cut after it
    return (int(fields[11]) + int(fields[12])) * _TICK_S


def own_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


@dataclass
class Run:
    """What one measurement window collected."""

    ping_s: list[float] = field(default_factory=list)
    answers: int = 0
    errors: int = 0
    frames: list[int] = field(default_factory=list)
    lateness_p99_ms: list[float] = field(default_factory=list)
    junk: list[tuple[str, float]] = field(default_factory=list)
    junk_raw: list[tuple[str, float]] = field(default_factory=list)


class RawHttp:
    """One keep-alive HTTP/1.1 connection, GETs only: leaner than an HTTP library, so the
    generator's CPU goes to load rather than to itself."""

    def __init__(self, host: str, port: int) -> None:
        self.host, self.port = host, port
        self._io: tuple[asyncio.StreamReader, asyncio.StreamWriter] | None = None

    async def get(self, path: str) -> tuple[int, bytes]:
        if self._io is None:
            self._io = await asyncio.open_connection(self.host, self.port)
        reader, writer = self._io
        try:
            writer.write(f"GET {path} HTTP/1.1\r\nHost: {self.host}:{self.port}\r\n\r\n".encode())
            head = await reader.readuntil(b"\r\n\r\n")
            lines = head.split(b"\r\n")
            fields = (h.partition(b":") for h in lines[1:])
            length = next(int(v) for k, _, v in fields if k.lower() == b"content-length")
            body = await reader.readexactly(length)
            if any(h.lower() == b"connection: close" for h in lines[1:]):
                self.close()
            return int(lines[0].split()[1]), body
        except (OSError, asyncio.IncompleteReadError, StopIteration):
            self.close()
            raise

    def close(self) -> None:
        if self._io is not None:
            self._io[1].close()
            self._io = None


async def rest_load(host: str, port: int, rate: float, stop: asyncio.Event, run: Run) -> None:
    """``rate`` requests/s on a fixed schedule; a request waits for a free connection, so a
    slow server shows as fewer answers/s, not as a generator that bursts to catch up."""
    pool: asyncio.Queue[RawHttp] = asyncio.Queue()
    for _ in range(_REST_CONNECTIONS):
        pool.put_nowait(RawHttp(host, port))
    inflight: set[asyncio.Task[None]] = set()

    async def one(path: str) -> None:
        conn = await pool.get()
        try:
            t0 = time.perf_counter()
            status, _ = await conn.get(path)
            dt = time.perf_counter() - t0
            if status != 200:
                run.errors += 1
                return
            run.answers += 1
            if path == "/api/ping":
                run.ping_s.append(dt)
        except (OSError, asyncio.IncompleteReadError, StopIteration):
            run.errors += 1
        finally:
            pool.put_nowait(conn)

    period, due, n = 1.0 / rate, time.perf_counter(), 0
    while not stop.is_set():
        due += period
        task = asyncio.create_task(one("/api/ping" if n % 2 else "/api/state"))
        inflight.add(task)
        task.add_done_callback(inflight.discard)
        n += 1
        await asyncio.sleep(max(0.0, due - time.perf_counter()))
    await asyncio.gather(*inflight, return_exceptions=True)
    while not pool.empty():
        pool.get_nowait().close()


async def ws_reader(url: str, stop: asyncio.Event, on: asyncio.Event, run: Run, i: int) -> None:
    async with connect(url.replace("http", "ws", 1) + "/ws", max_size=None) as ws:
        while not stop.is_set():
            try:
                await asyncio.wait_for(ws.recv(decode=False), 0.5)
            except TimeoutError:
                continue
            if on.is_set():
                run.frames[i] += 1


async def lateness(url: str, stop: asyncio.Event, run: Run) -> None:
    async with httpx.AsyncClient(base_url=url, timeout=10) as c:
        while not stop.is_set():
            await asyncio.sleep(1.0)
            stats = (await c.get("/api/state")).json()["loop_stats"]
            run.lateness_p99_ms.append(stats["lateness_p99_ms"])


async def junk(url: str, stop: asyncio.Event, run: Run) -> None:
    """1 MB bodies every 0.5 s, the fourth one 50 MB; each on its own connection (a 413
    closes it): the 413 or the error, and the time until it."""
    big = b"{" + b'"x": 1,' * 7_500_000 + b"}"  # ~50 MB
    n = 0
    while not stop.is_set():
        body = big if n == 3 else _JUNK_MB
        n += 1
        async with httpx.AsyncClient(base_url=url, timeout=30) as c:
            t0 = time.perf_counter()
            try:
                r = await c.post(
                    "/api/move", content=body, headers={"content-type": "application/json"}
                )
                run.junk.append((str(r.status_code), time.perf_counter() - t0))
            except httpx.TransportError as exc:
                run.junk.append((type(exc).__name__, time.perf_counter() - t0))
        await asyncio.sleep(0.5)


async def junk_raw(host: str, port: int, stop: asyncio.Event, run: Run) -> None:
    """The same bodies on a raw socket that reads while it sends, as curl does: the time
    from the request's headers to the answer's status line, so the server's answer time,
    not the client's upload of a body it was refused."""
    n = 0
    while not stop.is_set():
        size = 50_000_000 if n == 3 else len(_JUNK_MB)
        n += 1
        reader, writer = await asyncio.open_connection(host, port)
        head = (f"POST /api/move HTTP/1.1\r\nHost: {host}:{port}\r\n"
                f"Content-Type: application/json\r\nContent-Length: {size}\r\n\r\n")  # fmt: skip

        async def body(writer: asyncio.StreamWriter = writer, left: int = size) -> None:
            chunk = b" " * 65_536
            with contextlib.suppress(OSError):
                while left > 0:
                    writer.write(chunk[: min(left, len(chunk))])
                    left -= len(chunk)
                    await writer.drain()

        t0 = time.perf_counter()
        writer.write(head.encode())
        sending = asyncio.create_task(body())
        try:
            status = (await asyncio.wait_for(reader.readline(), 10)).split()
            run.junk_raw.append((status[1].decode() if len(status) > 1 else "closed",
                                 time.perf_counter() - t0))  # fmt: skip
        except (OSError, TimeoutError) as exc:
            run.junk_raw.append((type(exc).__name__, time.perf_counter() - t0))
        sending.cancel()
        with contextlib.suppress(asyncio.CancelledError, OSError):
            await sending
        writer.close()
        await asyncio.sleep(0.5)


async def window(
    url: str, clients: int, rate: float, seconds: float, with_junk: bool, pids: tuple[int, int]
) -> dict[str, Any]:
    web_pid, stage_pid = pids
    host, port = url.removeprefix("http://").split(":")
    run = Run(frames=[0] * clients)
    stop, counting = asyncio.Event(), asyncio.Event()
    tasks: list[asyncio.Task[None]] = []

    def spawn(coro: Coroutine[Any, Any, None]) -> None:
        tasks.append(asyncio.create_task(coro))

    for i in range(clients):
        spawn(ws_reader(url, stop, counting, run, i))
        if i % 25 == 24:
            await asyncio.sleep(0.05)  # the handshakes in batches: no accept backlog overflow
    await asyncio.sleep(2.0)  # every client connected and streaming
    if rate > 0:  # 0: the stream alone, so the web CPU is the broadcast's
        spawn(rest_load(host, int(port), rate, stop, run))
    spawn(lateness(url, stop, run))
    if with_junk:
        spawn(junk(url, stop, run))
        spawn(junk_raw(host, int(port), stop, run))
    await asyncio.sleep(1.0)  # the load running before the window opens
    # This generator's own full collections (200 clients' worth of objects) paused it for
    # 30-50 ms, and every reply waiting meanwhile counted as the console's latency.
    gc.collect()
    gc.freeze()
    gc.disable()
    run.ping_s.clear()
    run.answers = run.errors = 0
    web0, stage0, own0, t0 = cpu_s(web_pid), cpu_s(stage_pid), own_cpu_s(), time.perf_counter()
    counting.set()
    await asyncio.sleep(seconds)
    counting.clear()
    elapsed = time.perf_counter() - t0
    web1, stage1, own1 = cpu_s(web_pid), cpu_s(stage_pid), own_cpu_s()
    answers, pings = run.answers, list(run.ping_s)
    gc.enable()
    gc.unfreeze()
    stop.set()
    results = await asyncio.gather(*tasks, return_exceptions=True)
    failures = [r for r in results if isinstance(r, BaseException)]
    ping_ms = np.array(pings) * 1e3 if pings else np.array([float("nan")])
    per_client = [f / elapsed for f in run.frames] or [0.0]
    out: dict[str, Any] = {
        "clients": clients,
        "rate": rate,
        "ping_p50_ms": float(np.percentile(ping_ms, 50)),
        "ping_p99_ms": float(np.percentile(ping_ms, 99)),
        "ping_max_ms": float(ping_ms.max()),
        "rest_answers_per_s": answers / elapsed,
        "rest_errors": run.errors,
        "frames_per_client_s_min": min(per_client),
        "frames_per_client_s_median": statistics.median(per_client),
        "frames_per_s": sum(run.frames) / elapsed,
        "web_cpu_pct": 100 * (web1 - web0) / elapsed,
        # REST included: the curve's fit (``saturation``) separates the two.
        "web_cpu_us_per_frame": 1e6 * (web1 - web0) / sum(run.frames)
        if any(run.frames)
        else float("nan"),
        "stage_cpu_pct": 100 * (stage1 - stage0) / elapsed,
        "generator_cpu_pct": 100 * (own1 - own0) / elapsed,
        "lateness_p99_ms_worst": max(run.lateness_p99_ms, default=float("nan")),
        "task_failures": len(failures),
    }
    if with_junk:
        refused = [t for s, t in run.junk if s == "413"]
        out["junk_sent"] = len(run.junk)
        out["junk_413"] = len(refused)
        out["junk_other"] = sorted({s for s, _ in run.junk if s != "413"})
        out["junk_413_max_ms"] = max(refused, default=float("nan")) * 1e3
        answered = [t for st, t in run.junk_raw if st == "413"]
        out["raw_sent"] = len(run.junk_raw)
        out["raw_413"] = len(answered)
        out["raw_other"] = sorted({st for st, _ in run.junk_raw if st != "413"})
        out["raw_413_p50_ms"] = float(np.percentile(answered, 50)) * 1e3 if answered else None
        out["raw_413_max_ms"] = max(answered, default=float("nan")) * 1e3
    return out


def loadavg() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


_COLUMNS = "clients web_cpu% us/frame ping_p50 ping_p99 ping_max rest/s frames/s gen_cpu% load"


def row(r: dict[str, Any]) -> str:
    return (
        f"{r['clients']:7d} {r['web_cpu_pct']:8.1f} {r['web_cpu_us_per_frame']:8.1f} "
        f"{r['ping_p50_ms']:8.2f} {r['ping_p99_ms']:8.2f} {r['ping_max_ms']:8.1f} "
        f"{r['rest_answers_per_s']:6.0f} {r['frames_per_client_s_min']:8.1f} "
        f"{r['generator_cpu_pct']:8.1f} {loadavg()}"
    )


def saturation(rows: list[dict[str, Any]]) -> str:
    """A line through web CPU against frames delivered per second: its slope is what one
    frame costs, its intercept the REST load; where it reaches one core (100 %) the web
    process saturates. CPU seconds spent, unlike latency, hardly depend on what else runs."""
    x = np.array([r["frames_per_s"] for r in rows])
    y = np.array([r["web_cpu_pct"] for r in rows])
    if len(rows) < 2 or np.ptp(x) == 0:
        return "saturation: needs two or more client counts"
    slope, intercept = np.polyfit(x, y, 1)
    if slope <= 0:  # fewer frames delivered as clients were added: starved, not measured
        return f"no fit: web CPU fell as clients were added (slope {slope * 1e4:.1f} µs)"
    frames = (100.0 - intercept) / slope
    hz = statistics.median(r["frames_per_client_s_median"] for r in rows if r["clients"])
    return (
        f"fit: web CPU % = {intercept:.1f} + {slope * 1e4:.2f} µs x frames/s; one core at "
        f"{frames:.0f} frames/s, about {frames / hz:.0f} clients at {hz:.0f} Hz"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=200)
    parser.add_argument("--rate", type=float, default=500.0, help="REST requests/s")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--ws-hz", type=float, default=30.0)
    parser.add_argument("--junk", action="store_true", help="also post 1 MB (one 50 MB) bodies")
    parser.add_argument("--curve", action="store_true", help="sweep the number of clients")
    parser.add_argument("--curve-clients", default="0,25,50,100,200")
    args = parser.parse_args()
    print(f"load average before start: {loadavg()}")
    proc, url = start_console("--ws-hz", str(args.ws_hz), stderr=subprocess.DEVNULL)
    try:
        procs = httpx.get(f"{url}/api/health").json()["processes"]
        pids = (procs["web"]["pid"], procs["stage"]["pid"])
        sweep = [int(n) for n in args.curve_clients.split(",")] if args.curve else [args.clients]
        rows = []
        if args.curve:
            print(_COLUMNS)
        for n in sweep:
            r = run_loop(window(url, n, args.rate, args.seconds, args.junk, pids))
            rows.append(r)
            if args.curve:
                print(row(r), flush=True)
                continue
            for k, v in r.items():
                print(f"  {k}: {round(v, 2) if isinstance(v, float) else v}")
            print(f"  load average: {loadavg()}")
        if args.curve:
            print(saturation(rows))
    finally:
        proc.send_signal(signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=30)


def run_loop(coro: Coroutine[Any, Any, dict[str, Any]]) -> dict[str, Any]:
    try:
        import uvloop
    except ImportError:
        return asyncio.run(coro)
    return uvloop.run(coro)


if __name__ == "__main__":
    main()
