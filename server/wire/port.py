"""What the web side holds of the stage: a port, whichever layout carries it.

Routes, the websocket fan-out and the 3D view read the latest snapshot, the stage's info
and the kinematics locally (they arrive on the stream, never a round trip), and cross to
the stage process only through ``call`` (an operation of ``server.wire.ops``) and
``halt``, both awaited, never run on the event loop's own thread. ``StageLink`` carries
them over the Unix sockets of ``microstage serve``; ``LocalLink`` to a stage service in
the same process (tests, ``--single-process``). Threads that are not the event loop's
(viser's callbacks) use ``call_blocking``.
"""

from __future__ import annotations

import asyncio
import math
from typing import Any, Protocol, TypeVar

from server.common.errors import NotConnectedError
from server.common.events import EventBus
from server.common.snapshot import ClockName, StateSnapshot
from server.common.stage_info import StageInfo
from server.common.twin_status import TwinSummary
from server.wire.ops import Op
from sim.kinematics import StageKinematics
from sim.types import Pose
from sim.workspace import Reachability

A = TypeVar("A")
R = TypeVar("R")


class StagePort(Protocol):
    """The stage as the web side sees it; see the module docstring."""

    @property
    def bus(self) -> EventBus: ...

    @property
    def info(self) -> StageInfo: ...

    @property
    def kinematics(self) -> StageKinematics: ...

    @property
    def rate_hz(self) -> float: ...

    @property
    def clock(self) -> ClockName: ...

    @property
    def running(self) -> bool: ...

    @property
    def down_reason(self) -> str | None: ...

    def process(self) -> dict[str, Any] | None: ...

    def storage(self) -> dict[str, Any]: ...

    def twin(self) -> TwinSummary: ...

    def snapshot(self) -> StateSnapshot: ...

    def check(self, pose: Pose) -> Reachability: ...

    async def call(self, op: Op[A, R], args: A) -> R: ...

    async def halt(self, source: str) -> None: ...

    def call_blocking(self, op: Op[A, R], args: A) -> R: ...

    async def start(self) -> None: ...

    async def stop(self) -> None: ...

    async def wait_ready(self, timeout_s: float) -> bool: ...


class PortBase:
    """What both links share: the local dry run and the bridge from other threads."""

    _loop: asyncio.AbstractEventLoop | None = None

    @property
    def info(self) -> StageInfo:
        raise NotImplementedError

    @property
    def kinematics(self) -> StageKinematics:
        raise NotImplementedError

    def check(self, pose: Pose) -> Reachability:
        """Dry run, computed here with the stage's own kinematics: no round trip."""
        if not all(math.isfinite(v) for v in pose):
            raise ValueError("pose must be finite")
        return self.kinematics.check(self.info.stroke, Pose(*pose))

    async def call(self, op: Op[A, R], args: A) -> R:
        raise NotImplementedError

    def call_blocking(self, op: Op[A, R], args: A) -> R:
        """``call`` from a thread that is not the event loop's (viser's callbacks)."""
        loop = self._loop
        if loop is None or loop.is_closed():
            raise NotConnectedError("the web side's link has not started")
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is loop:
            raise RuntimeError("call_blocking on the event loop's thread would block it: await")
        future = asyncio.run_coroutine_threadsafe(self.call(op, args), loop)
        return future.result()
