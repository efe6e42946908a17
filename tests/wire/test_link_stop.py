"""The web side's link stops when asked, whatever its stream is doing: a cancellation that
lands as a frame arrives is not swallowed (Python 3.11's ``asyncio.wait_for`` swallowed it,
and the link's ``stop()`` then waited forever for a follower that went on reading)."""

from __future__ import annotations

import asyncio
import random
import time
from pathlib import Path

from server.common.events import EventBus
from server.wire.link import StageLink
from tests.console_fixtures import stage_behind_sockets

STOPS = 40


def test_the_link_stops_at_once_while_its_stream_runs_at_full_rate(tmp_path: Path) -> None:
    rng = random.Random(7)

    async def one(ipc_dir: Path) -> float:
        link = StageLink(ipc_dir, EventBus(None), stream_hz=500.0)
        await link.start()
        assert await link.wait_ready(10.0), link.down_reason
        await asyncio.sleep(rng.uniform(0.0, 0.01))  # anywhere in the 2 ms between frames
        t0 = time.perf_counter()
        async with asyncio.timeout(5.0):
            await link.stop()
        return time.perf_counter() - t0

    async def all_stops(ipc_dir: Path) -> list[float]:
        return [await one(ipc_dir) for _ in range(STOPS)]

    with stage_behind_sockets(tmp_path, "stop-") as (_, ipc_dir):
        took_s = asyncio.run(all_stops(ipc_dir))
    assert max(took_s) < 0.5, sorted(took_s)[-3:]
