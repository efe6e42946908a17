"""The web process's link to the stage process, on the event loop, never blocking it.

Commands are awaited on connections of a small pool (concurrent callers never queue behind
one another; a waiting move holds only its own); each has its deadline, after which the
caller gets ``NotConnectedError`` (503) while everyone else goes on. Halts go down the halt
socket on a connection of their own. Snapshots and events arrive on a stream the link
keeps subscribed, so a state read never crosses: when the stream falls silent for a
second, or ends, the link is down, says why, and comes back by itself. Events are
numbered by this side's bus, so a restarted stage process (which counts from 1 again)
never hides its events from the pages.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import struct
import time
from pathlib import Path
from typing import Any, TypeVar

from server.common.calibrations import kinematics_from_wire
from server.common.errors import NotConnectedError
from server.common.events import EventBus
from server.common.snapshot import ClockName, StateSnapshot
from server.common.stage_info import StageInfo
from server.common.twin_status import OFF, TwinSummary
from server.wire import codec, framing, ops
from server.wire.ops import Op
from server.wire.port import PortBase
from sim.kinematics import StageKinematics
from sim.types import FloatArray

log = logging.getLogger(__name__)

A = TypeVar("A")
R = TypeVar("R")
_RETRY_S = 0.1  # between attempts to reach a stage process that is not (yet) there
_CONNECT_S = 1.0
_HALT_TIMEOUT_S = 1.0
_STREAM_STALE_S = 1.0  # a silent stream this long means the stage process hangs
_POOL_KEPT = 16
_HEADER = struct.Struct(">I")
Conn = tuple[asyncio.StreamReader, asyncio.StreamWriter]


class StageLink(PortBase):
    """The stage process at ``ipc_dir``; see the module docstring."""

    def __init__(self, ipc_dir: Path, bus: EventBus, stream_hz: float = 100.0) -> None:
        self._command_path = str(ipc_dir / framing.COMMAND_SOCKET)
        self._halt_path = str(ipc_dir / framing.HALT_SOCKET)
        self.bus = bus
        self._stream_hz = stream_hz
        self._pool: list[Conn] = []
        self._halt_idle: Conn | None = None
        self._ready = asyncio.Event()
        self._snapshot: StateSnapshot | None = None
        self._down: str | None = "waiting for the stage process"
        self._follower: asyncio.Task[None] | None = None
        self._hello: ops.Hello | None = None
        self._kinematics = StageKinematics.default()
        self._kinematics_version = 0
        self._storage: dict[str, Any] = {"ok": True, "error": None, "lost_events": 0}
        self._twin = OFF
        self._info_version = -1
        self.epoch = ""

    # --- the link's own life --------------------------------------------------------------

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._follower = asyncio.create_task(self._follow_forever(), name="stage-link")

    async def stop(self) -> None:
        if self._follower is not None:
            self._follower.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._follower
        for _, writer in self._pool:
            writer.close()
        self._pool.clear()
        if self._halt_idle is not None:
            self._halt_idle[1].close()

    async def wait_ready(self, timeout_s: float) -> bool:
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout_s):
                await self._ready.wait()
        return self._down is None

    @property
    def down_reason(self) -> str | None:
        return self._down

    @property
    def info(self) -> StageInfo:
        if self._hello is None:
            raise NotConnectedError(self._down or "the stage process has not said hello yet")
        return self._hello.info

    @property
    def kinematics(self) -> StageKinematics:
        return self._kinematics

    @property
    def rate_hz(self) -> float:
        return 0.0 if self._hello is None else self._hello.rate_hz

    @property
    def clock(self) -> ClockName:
        return "wall" if self._hello is None else self._hello.clock

    @property
    def running(self) -> bool:
        snap = self._snapshot
        return self._down is None and snap is not None and snap.stats.ticks > 0

    def process(self) -> dict[str, Any] | None:
        if self._down is not None or self._hello is None or self._snapshot is None:
            return None
        stage = dict(self._hello.process)
        stage["uptime_s"] = time.time() - float(stage["started_s"])
        stage["ticks"] = self._snapshot.tick
        return stage

    def storage(self) -> dict[str, Any]:
        return self._storage  # the stage process writes; it says how that goes

    def twin(self) -> TwinSummary:
        return self._twin  # as the last stream message had it

    def snapshot(self) -> StateSnapshot:
        """The latest streamed state; NotConnectedError while the stage process is away."""
        snap = self._snapshot
        if self._down is not None or snap is None:
            raise NotConnectedError(self._down or "no state from the stage process yet")
        return snap

    async def _follow_forever(self) -> None:
        while True:
            try:
                await self._follow()
            except (OSError, EOFError, ValueError, KeyError, TimeoutError) as exc:
                why = (
                    f"silent for {_STREAM_STALE_S:g} s"
                    if isinstance(exc, TimeoutError)
                    else _why(exc)
                )
                reason = f"the stage process is not answering ({type(exc).__name__}: {why})"
                if self._down is None:
                    log.error("%s", reason)
                    self.bus.publish("stage_lost", "web", reason=reason)
                self._mark_down(reason)
            await asyncio.sleep(_RETRY_S)

    def _mark_down(self, reason: str) -> None:
        self._down = reason
        self._ready.set()  # whoever waits for the first contact learns it failed
        for _, writer in self._pool:
            writer.close()
        self._pool.clear()

    async def _follow(self) -> None:
        """Greet the stage process, then read its stream until it ends or falls silent."""
        reader, writer = await _open(self._command_path)
        try:
            writer.write(framing.encode({"op": ops.HELLO.name, "args": {}}))
            async with asyncio.timeout(ops.CALL_TIMEOUT_S):
                reply, rows = await _read_reply(reader)
            hello = ops.decode_result(ops.HELLO, reply, rows)
            # A stage process this link has not met since it last had one: a restart, whose
            # own events (its start, the restart itself) came before anyone subscribed.
            replaced = bool(self.epoch) and hello.epoch != self.epoch
            self._greet(hello)
            subscribe = ops.SubscribeArgs(self._stream_hz, since_seq=0 if replaced else None)
            args = ops.encode_args(ops.SUBSCRIBE, subscribe)
            writer.write(framing.encode({"op": ops.SUBSCRIBE.name, "args": args}))
            while True:
                async with asyncio.timeout(_STREAM_STALE_S):
                    message = await _read_frame(reader)
                await self._take(message)
        finally:
            writer.close()

    def _greet(self, hello: ops.Hello) -> None:
        if self.epoch and hello.epoch != self.epoch:
            log.info("a new stage process (pid %s): its events are numbered on", hello.process)
        self.epoch = hello.epoch
        self._hello = hello
        self._take_kinematics(hello.kinematics)

    def _take_kinematics(self, wire: dict[str, Any]) -> None:
        self._kinematics = kinematics_from_wire(wire)
        self._kinematics_version = int(wire.get("version", 0))

    async def _take(self, message: dict[str, Any]) -> None:
        info_version = int(message.get("info_version", 0))
        if info_version != self._info_version:  # the stage's info was replaced: read it anew
            self._greet(await self._call_on(ops.HELLO, ops.NoArgs(), True))
            self._info_version = info_version
        snap = codec.snapshot_from_wire(message["snapshot"])
        if snap.kinematics_version != self._kinematics_version:  # a calibration: take it
            self._take_kinematics(await self._call_on(ops.KINEMATICS, ops.NoArgs(), True))
        for e in message["events"]:
            self.bus.inject(codec.event_from_wire(e))
        self._storage = message["storage"]
        self._twin = codec.twin_summary_from_wire(message.get("twin"))
        self._snapshot = snap
        if self._down is not None:
            log.info("stage process %s reached", self._hello and self._hello.process.get("pid"))
            self._down = None
        self._ready.set()

    # --- calls ------------------------------------------------------------------------

    async def call(self, op: Op[A, R], args: A) -> R:
        """One operation's result, or its refusal raised; NotConnectedError (503) when the
        stage process is away or does not answer within the operation's deadline."""
        return await self._call_on(op, args, False)

    async def _call_on(self, op: Op[A, R], args: A, even_if_down: bool) -> R:
        if self._down is not None and not even_if_down:
            raise NotConnectedError(self._down)
        deadline_s = op.reply_within_s(args)
        request = framing.encode({"op": op.name, "args": ops.encode_args(op, args)})
        conn = self._pool.pop() if self._pool else None
        try:
            if conn is None:
                async with asyncio.timeout(_CONNECT_S):
                    conn = await _open(self._command_path)
            conn[1].write(request)
            async with asyncio.timeout(deadline_s):
                reply, rows = await _read_reply(conn[0])
        except TimeoutError:
            if conn is not None:
                conn[1].close()
            raise NotConnectedError(
                f"the stage process did not answer {op.name!r} within {deadline_s:g} s"
            ) from None
        except (OSError, ConnectionError, asyncio.IncompleteReadError) as exc:
            if conn is not None:
                conn[1].close()
            raise NotConnectedError(f"the stage process did not answer {op.name!r}: {exc}") from exc
        if len(self._pool) < _POOL_KEPT:
            self._pool.append(conn)
        else:
            conn[1].close()
        return ops.decode_result(op, reply, rows)

    async def halt(self, source: str) -> None:
        """Down the halt socket, on a connection of its own (a fresh one while another halt
        is out), answered once the stage process confirms it; NotConnectedError (503) when
        it does not within a second (a stage process that is gone comes back halted). A
        kept connection that fails (its stage process was replaced) is retried once, fresh."""
        line = b"H" + source.encode("utf-8", "replace")[:120].replace(b"\n", b" ") + b"\n"
        kept, self._halt_idle = self._halt_idle, None  # taken: a second halt opens its own
        if kept is not None:
            try:
                await self._halt_on(kept, line, source)
                return
            except NotConnectedError:
                pass
        conn = None
        try:
            async with asyncio.timeout(_HALT_TIMEOUT_S):
                conn = await _open(self._halt_path)
        except (OSError, TimeoutError) as exc:
            log.error("halt from %s could not be sent: %r", source, exc)
            raise NotConnectedError(
                f"the halt could not be sent: {self._down or _why(exc)}"
            ) from None
        await self._halt_on(conn, line, source)

    async def _halt_on(self, conn: Conn, line: bytes, source: str) -> None:
        t0 = time.perf_counter()
        sent_ms: float | None = None
        try:
            conn[1].write(line)
            async with asyncio.timeout(_HALT_TIMEOUT_S):
                await conn[1].drain()
            sent_ms = (time.perf_counter() - t0) * 1e3
            async with asyncio.timeout(_HALT_TIMEOUT_S):
                ack = await conn[0].readexactly(1)
        except (OSError, TimeoutError, asyncio.IncompleteReadError) as exc:
            conn[1].close()
            log.error("halt from %s not confirmed by the stage process: %r", source, exc)
            why = self._down or _why(exc)
            if sent_ms is None:
                raise NotConnectedError(f"the halt could not be sent: {why}") from None
            raise NotConnectedError(
                f"the halt was sent in {sent_ms:.1f} ms, but the stage process did not "
                f"confirm it within {_HALT_TIMEOUT_S:g} s ({why})"
            ) from None
        if ack != framing.HALT_ACK:
            conn[1].close()
            raise NotConnectedError(f"the stage process answered the halt with {ack!r}")
        self._keep_for_halts(conn)  # another halt may have parked one while this one waited
        log.debug("halt from %s sent in %.2f ms, confirmed", source, sent_ms)

    def _keep_for_halts(self, conn: Conn) -> None:
        if self._halt_idle is None:
            self._halt_idle = conn
        else:
            conn[1].close()


def _why(exc: BaseException) -> str:
    if isinstance(exc, asyncio.IncompleteReadError):
        return "the connection closed"
    if isinstance(exc, TimeoutError):
        return "no answer in time"
    return str(exc) or type(exc).__name__


async def _open(path: str) -> Conn:
    return await asyncio.open_unix_connection(path, limit=framing.MAX_FRAME + 16)


async def _read_frame(reader: asyncio.StreamReader) -> dict[str, Any]:
    (n,) = _HEADER.unpack(await reader.readexactly(_HEADER.size))
    if n > framing.MAX_FRAME:
        raise framing.ProtocolError(f"frame of {n} bytes exceeds {framing.MAX_FRAME}")
    message = json.loads(await reader.readexactly(n))
    if not isinstance(message, dict):
        raise framing.ProtocolError("a frame must hold a JSON object")
    return message


async def _read_reply(reader: asyncio.StreamReader) -> tuple[dict[str, Any], FloatArray | None]:
    message = await _read_frame(reader)
    n = framing.blob_size(message)
    if "blob" not in message:
        return message, None
    (size,) = _HEADER.unpack(await reader.readexactly(_HEADER.size))
    if size != n:
        raise framing.ProtocolError(f"binary frame of {size} bytes, announced {n}")
    return message, framing.rows_from(message, await reader.readexactly(n))
