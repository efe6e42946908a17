"""The web side's port to a stage service in the same process: the in-process layout.

Tests on a virtual clock and ``microstage serve --single-process`` run the stage side
beside the web app; this link crosses to it through the very same table and codecs as the
Unix sockets do (arguments encoded, the handler dispatched, the reply decoded), on worker
threads, so no route ever runs the stage's work on the event loop. A halt has a thread of
its own and never queues behind a waiting call.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
from collections.abc import Callable
from typing import Any, TypeVar

from server.common.calibrations import kinematics_from_wire
from server.common.events import EventBus
from server.common.snapshot import ClockName, StateSnapshot
from server.common.stage_info import StageInfo
from server.common.twin_status import TwinSummary
from server.wire import ops
from server.wire.ops import Op
from server.wire.port import PortBase
from server.wire.serve import Dispatcher, StreamSource
from sim.kinematics import StageKinematics

A = TypeVar("A")
R = TypeVar("R")
_WORKERS = 32  # calls at once (a waiting move holds one); more queue for a free worker


class LocalLink(PortBase):
    """A port to the stage side of this process; see the module docstring."""

    def __init__(
        self,
        dispatcher: Dispatcher,
        source: StreamSource,
        bus: Callable[[], EventBus],
        halt: Callable[[str], None],
        start: Callable[[], None],
        stop: Callable[[], None],
        running: Callable[[], bool],
        storage: Callable[[], dict[str, Any]],
    ) -> None:
        self._dispatcher = dispatcher
        self._source = source
        self._bus = bus
        self._halt = halt
        self._start = start
        self._stop = stop
        self._running = running
        self._storage = storage
        self._calls = _pool(_WORKERS, "stage-call")
        self._halts = _pool(1, "stage-halt")
        self._hello: ops.Hello | None = None
        self._kinematics = StageKinematics.default()
        self._kinematics_version = -1
        self._users = 0  # lifespans of the app now running on this link
        self._info_version = -1

    async def start(self) -> None:
        """Start the stage side, once however many lifespans of the app use it at a time
        (a test client within another), and again after the last one stopped."""
        self._users += 1
        if self._users > 1:
            return
        self._loop = asyncio.get_running_loop()
        self._calls, self._halts = _pool(_WORKERS, "stage-call"), _pool(1, "stage-halt")
        self._hello = None
        await self._loop.run_in_executor(self._calls, self._start)
        self._hello = self._now(ops.HELLO, ops.NoArgs())

    async def stop(self) -> None:
        self._users -= 1
        if self._users > 0:
            return
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(self._calls, self._stop)
        self._calls.shutdown(wait=False, cancel_futures=True)
        self._halts.shutdown(wait=False)

    async def wait_ready(self, timeout_s: float) -> bool:
        return self._hello is not None

    @property
    def bus(self) -> EventBus:
        """The stage side's own bus: one process, one numbering of events."""
        return self._bus()

    @property
    def down_reason(self) -> str | None:
        return None if self._hello is not None else "the stage service has not started"

    @property
    def info(self) -> StageInfo:
        return self._hello_now().info

    @property
    def kinematics(self) -> StageKinematics:
        version = self._source.snapshot().kinematics_version
        if version != self._kinematics_version:  # a calibration was applied: take it
            wire = self._now(ops.KINEMATICS, ops.NoArgs())
            self._kinematics = kinematics_from_wire(wire)
            self._kinematics_version = int(wire.get("version", version))
        return self._kinematics

    @property
    def rate_hz(self) -> float:
        return self._hello_now().rate_hz

    @property
    def clock(self) -> ClockName:
        return self._hello_now().clock

    @property
    def running(self) -> bool:
        return self._running()

    def process(self) -> dict[str, Any] | None:
        return self._now(ops.PROCESS, ops.NoArgs())

    def storage(self) -> dict[str, Any]:
        return self._storage()

    def twin(self) -> TwinSummary:
        return self._source.twin_summary()

    def snapshot(self) -> StateSnapshot:
        return self._source.snapshot()

    async def call(self, op: Op[A, R], args: A) -> R:
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._calls, self._now, op, args)

    async def halt(self, source: str) -> None:
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(self._halts, self._halt, source)

    def _now(self, op: Op[A, R], args: A) -> R:
        """The operation through the wire's encoding, in this thread."""
        reply = self._dispatcher.dispatch(op.name, ops.encode_args(op, args))
        return ops.decode_result(op, reply.message, reply.blob)

    def _hello_now(self) -> ops.Hello:
        version = self._source.info_version()
        if self._hello is None or version != self._info_version:
            self._hello = self._now(ops.HELLO, ops.NoArgs())
            self._info_version = version
        return self._hello


def _pool(workers: int, name: str) -> concurrent.futures.ThreadPoolExecutor:
    return concurrent.futures.ThreadPoolExecutor(workers, name)
