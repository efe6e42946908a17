"""What the twin costs the live console's 1 kHz loop: the loop's tick duration and lateness
with the twin's thread on and off, on the simulated stage and the wall clock.

The twin runs off the tick (``server.stage_process.twin_watch``: 20 Hz batches from the
recorder), so what it can cost the tick is the CPU and the GIL it takes beside it. For
each setting a ``StageService`` runs random moves (holds 0.05-0.5 s) for ``SECONDS`` after
the twin has calibrated (30 s, not measured), and every 2 s the loop's own statistics
(the last 2000 ticks) are read: the median of their tick p50, the worst tick p99, the
worst lateness p99 and max, the deadlines missed; the twin's CPU time per row beside them.
Run: ``python bench/bench_twin_live.py [SECONDS]`` (default 20).
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from server.common.settings import Settings
from server.stage_process.service import StageService


def _moves(service: StageService, seconds: float, rng: np.random.Generator) -> list[object]:
    console = service.console
    stroke = console.stage.info.stroke
    stats = []
    end = time.monotonic() + seconds
    next_read = time.monotonic() + 2.0
    while time.monotonic() < end:
        ext = rng.uniform(stroke.min_um + 0.5, stroke.max_um - 0.5, size=3)
        console.request_move(console.loop.pose_at(tuple(ext)), "bench")
        time.sleep(float(rng.uniform(0.05, 0.5)))
        if time.monotonic() >= next_read:
            stats.append(console.snapshot().stats)
            next_read += 2.0
    return stats


def run(twin: bool, seconds: float) -> str:
    data = Path(tempfile.mkdtemp(prefix="bench-twin-live-"))
    service = StageService(Settings(data_dir=data, view3d=False, realtime=False, twin=twin))
    service.start()
    rng = np.random.default_rng(1)
    try:
        _moves(service, 32.0, rng)  # the twin calibrates on these (the same moves when off)
        state = service.twin_status().state
        overruns0 = service.console.snapshot().stats.overruns
        stats = _moves(service, seconds, rng)
        overruns = service.console.snapshot().stats.overruns - overruns0
        cost = service.twin_status().cost_us_per_row
    finally:
        service.stop()
    tick_p50 = statistics.median(s.tick_p50_ms for s in stats) * 1e3  # type: ignore[attr-defined]
    tick_p99 = max(s.tick_p99_ms for s in stats) * 1e3  # type: ignore[attr-defined]
    late_p99 = max(s.lateness_p99_ms for s in stats) * 1e3  # type: ignore[attr-defined]
    late_max = max(s.lateness_max_ms for s in stats) * 1e3  # type: ignore[attr-defined]
    twin_cost = "-" if cost is None else f"{cost:.2f}"
    return (f"twin {'on ' if twin else 'off'} ({state:11s}) tick p50 {tick_p50:6.1f} µs  "
            f"worst p99 {tick_p99:6.1f} µs  lateness worst p99 {late_p99:7.1f} µs  "
            f"max {late_max:7.1f} µs  missed {overruns:3d}  twin {twin_cost} µs/row")  # fmt: skip


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
    for twin in (False, True):
        print(run(twin, seconds), flush=True)


if __name__ == "__main__":
    main()
