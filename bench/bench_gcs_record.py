"""Benchmark of the controller's own record (DRR?) riding on the GCS backend's ticks; prints
figures. The emulator runs in its own process (``microstage emulate``), over loopback.

1. the tick's round trip back to back: a plain reading tick, and one that also carries a
   ``DRR?`` chunk of N points (and ``DRL?``), for several N: p50/p99, round trips per tick;
2. a recorded step paced at ``--loop-hz`` (default: the stage's ``max_rate_hz``, the rate
   the console's loop runs at on that link), with the default settings (the chunk adapts
   to the tick): the record's points, the points per second read, the ticks it took and
   the time from on target (all ``ONT?``) to the record complete;
3. the same with a long record (``--long-margin-s`` past on target), for the read rate.

    .venv/bin/python bench/bench_gcs_record.py [--loop-hz 250] [--ticks 400]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.bench_gcs import pct, start_emulator, stop_emulator  # noqa: E402
from server.common.errors import NotConnectedError  # noqa: E402
from server.gcs import recording  # noqa: E402
from server.stage_process.backends.gcs import GCSStage  # noqa: E402
from server.web_process.testing import free_port  # noqa: E402
from sim.types import Actuators  # noqa: E402

A = Actuators(2.0, 2.0, 2.0)
B = Actuators(8.0, 6.0, 4.0)


def connected(stage: GCSStage) -> GCSStage:
    """Connect, retrying while the emulator still holds the previous client (one at a time)."""
    for _ in range(50):
        try:
            stage.connect()
            return stage
        except NotConnectedError:
            time.sleep(0.1)
    raise SystemExit("cannot connect to the emulator")


def chunk_ticks(port: int, chunk: int, ticks: int) -> None:
    """Ticks that each carry a DRR? of ``chunk`` points of a long record, back to back."""
    stage = GCSStage("127.0.0.1", port, record_settings=recording.Settings(
        chunk_points=chunk, margin_s=3.0, longest_s=3.0))  # fmt: skip
    connected(stage)
    stage.exchange(A, 0.0)
    time.sleep(0.05)
    stage.bind_record(stage.arm_record(), 1)
    stage.exchange(B, 0.0)
    rec = stage.records.current()  # the one the last tick armed
    assert rec is not None
    rec.tick_budget_s = math.inf  # a fixed chunk: this measures what N rows cost
    plain: list[float] = []
    carrying: list[float] = []
    t_end = time.monotonic() + 3.5
    while time.monotonic() < t_end or len(carrying) < ticks:
        trips, asked = stage.link.round_trips, rec.read
        t0 = time.perf_counter()
        stage.exchange(B, 0.0)
        dt = time.perf_counter() - t0
        assert stage.link.round_trips - trips == 1
        (carrying if rec.read > asked else plain).append(dt)
        if rec.state == "complete" or len(carrying) >= ticks:
            break
        time.sleep(0.0005)
    for label, times in ((f"tick + DRR? of {chunk:4d} points", carrying), ("plain tick", plain)):
        if times:
            print(f"  {label:30s} p50 {statistics.median(times) * 1e3:.3f} ms  "
                  f"p99 {pct(times, 99) * 1e3:.3f} ms  ({len(times)} ticks)")  # fmt: skip
    stage.close()


def paced(port: int, loop_hz: float, settings: recording.Settings, label: str) -> None:
    """A recorded step A -> B with ticks on fixed deadlines at ``loop_hz``."""
    stage = connected(GCSStage("127.0.0.1", port, record_settings=settings))
    loop_hz = loop_hz or stage.info.max_rate_hz  # the rate the console's loop would run at
    stage.exchange(A, 0.0)
    time.sleep(0.1)  # settled at A
    stage.bind_record(stage.arm_record(), 1)
    rec = stage.records.current()  # the request, which the next tick arms
    assert rec is not None
    period = 1.0 / loop_hz
    deadline = time.perf_counter()
    t_on = t_read = None
    ticks = read_ticks = 0
    trips0 = stage.link.round_trips
    tick_times: list[float] = []
    while True:
        deadline += period
        time.sleep(max(0.0, deadline - time.perf_counter()))
        t0 = time.perf_counter()
        r = stage.exchange(B, 0.0)
        tick_times.append(time.perf_counter() - t0)
        ticks += 1
        if t_on is None and all(r.on_target) and rec.state != "pending" and ticks > 1:
            t_on = time.perf_counter()
        if rec.state in ("reading", "complete") and t_read is None:
            t_read = time.perf_counter()
        if rec.state == "reading":
            read_ticks += 1
        if rec.state in ("complete", "failed"):
            break
    t_done = time.perf_counter()
    assert rec.state == "complete", rec.error
    assert t_on is not None
    assert t_read is not None
    trips = (stage.link.round_trips - trips0) / ticks
    print(f"  {label}, paced at {loop_hz:g} Hz (max_rate_hz {stage.info.max_rate_hz:g}):")
    print(f"    {rec.points} points at {rec.rate_hz:.0f} Hz "
          f"({rec.points / rec.rate_hz * 1e3:.1f} ms of record)")  # fmt: skip
    print(
        f"    read in {read_ticks + 1} ticks, {(t_done - t_read) * 1e3:.1f} ms: "
        f"{rec.points / (t_done - t_read):,.0f} points/s; round trips per tick {trips:.2f}"
    )
    print(f"    on target (ONT?) -> complete: {(t_done - t_on) * 1e3:.1f} ms "
          f"(of which the margin {settings.margin_s * 1e3:.0f} ms)")  # fmt: skip
    print(
        f"    tick p50 {statistics.median(tick_times) * 1e3:.3f} ms, "
        f"p99 {pct(tick_times, 99) * 1e3:.3f} ms, max {max(tick_times) * 1e3:.3f} ms"
    )
    stage.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--loop-hz", type=float, default=0.0, help="0: the stage's max_rate_hz")
    parser.add_argument("--ticks", type=int, default=400)
    parser.add_argument("--long-margin-s", type=float, default=0.5)
    args = parser.parse_args()
    port = free_port()
    emu = start_emulator(port)
    try:
        print("1. tick round trip, back to back, with and without a DRR? chunk")
        for chunk in (16, 64, 256):
            chunk_ticks(port, chunk, args.ticks)
        print("2. a recorded step, ticks paced on fixed deadlines")
        paced(port, args.loop_hz, recording.Settings(), "default (chunks of 64, margin 20 ms)")
        for chunk in (64, 256):
            settings = recording.Settings(chunk_points=chunk, margin_s=args.long_margin_s)
            paced(port, args.loop_hz, settings, f"long record, chunks of {chunk}")
    finally:
        print("emulator:", stop_emulator(emu).replace("\n", " | "))


if __name__ == "__main__":
    main()
