"""The stage process's end of the wire: every operation of ``server.wire.ops`` dispatched to its
one handler, served on the two Unix sockets.

``Dispatcher`` binds the table to an object whose methods are marked with ``handles(op)``
(``server.stage_process.endpoint``): every operation must have exactly one handler, checked
when it is built. It decodes the arguments, calls the handler and encodes the result or
the refusal; the in-process link (``server.wire.local``) calls it directly, ``StageServer``
over ``stage.sock`` (commands and the stream) and ``halt.sock`` (halts only, one line in,
one byte back, on a thread that does nothing else).
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeVar

from server.common.errors import StageError
from server.common.events import Event
from server.common.snapshot import StateSnapshot
from server.common.twin_status import TwinSummary
from server.wire import codec, framing, ops
from server.wire.ops import Op
from sim.types import FloatArray

log = logging.getLogger(__name__)

A = TypeVar("A")
R = TypeVar("R")
Handler = Callable[[Any, Any], Any]
_MAX_STREAM_HZ = 500.0
_HANDLES = "__wire_op__"


def handles(op: Op[A, R]) -> Callable[[Callable[[Any, A], R]], Callable[[Any, A], R]]:
    """Mark a method as the handler of ``op`` (its one argument is ``op.args``)."""

    def mark(method: Callable[[Any, A], R]) -> Callable[[Any, A], R]:
        setattr(method, _HANDLES, op.name)
        return method

    return mark


@dataclass(frozen=True)
class Reply:
    """A reply as it crosses: ``ok`` and the result's JSON (or the refusal), and the rows."""

    message: dict[str, Any]
    blob: FloatArray | None = None


class Dispatcher:
    """The table bound to ``endpoint``'s handlers; see the module docstring."""

    def __init__(self, endpoint: object) -> None:
        found: dict[str, Callable[[Any], Any]] = {}
        for name in dir(type(endpoint)):
            op_name = getattr(getattr(type(endpoint), name, None), _HANDLES, None)
            if op_name is None:
                continue
            if op_name in found:
                raise TypeError(f"two handlers of operation {op_name!r}")
            found[op_name] = getattr(endpoint, name)
        served = {op.name for op in ops.OPS if op.transport != "stream"}
        missing, unknown = served - set(found), set(found) - served
        if missing or unknown:
            raise TypeError(f"handlers missing for {sorted(missing)}, unknown {sorted(unknown)}")
        self._handlers = found

    def call(self, op: Op[A, R], args: A) -> R:
        """Run ``op``'s handler here, typed: the in-process layout's shortcut."""
        result: R = self._handlers[op.name](args)
        return result

    def dispatch(self, name: str, wire_args: Any) -> Reply:
        """One request as it came off the wire, answered as it goes back."""
        op = ops.BY_NAME.get(name)
        if op is None or op.transport == "stream":
            return _refusal(ValueError(f"unknown operation {name!r}"))
        try:
            args = ops.decode_args(op, wire_args)
        except ValueError as exc:
            return _refusal(ValueError(f"{name}: bad arguments: {exc}"))
        try:
            result = self._handlers[name](args)
            data, blob = op.result.encode(result)
        except (ValueError, KeyError) as exc:
            return _refusal(exc)
        except TypeError as exc:  # arguments the handler cannot take: invalid input
            log.exception("operation %r failed", name)
            return _refusal(ValueError(str(exc)))
        except Exception as exc:
            if not isinstance(exc, StageError):
                log.exception("operation %r failed", name)
            return _refusal(exc)
        return Reply({"ok": True, "result": data}, blob)


def _refusal(exc: Exception) -> Reply:
    return Reply({"ok": False, "error": codec.error_to_wire(exc)})


class StreamSource(Protocol):
    """What the stream sends: the latest snapshot, new events, the storage's health."""

    epoch: str

    def snapshot(self) -> StateSnapshot: ...

    def events_since(self, seq: int) -> list[Event]: ...

    def last_seq(self) -> int: ...

    def info_version(self) -> int: ...

    def storage(self) -> dict[str, Any]: ...

    def twin_summary(self) -> TwinSummary: ...


class StageServer:
    """``dispatcher`` and ``halt`` on the two Unix sockets of ``ipc_dir``."""

    def __init__(
        self,
        dispatcher: Dispatcher,
        halt: Callable[[str], None],
        stream: StreamSource,
        ipc_dir: Path,
    ) -> None:
        self._dispatcher = dispatcher
        self._halt = halt
        self._source = stream
        self.ipc_dir = ipc_dir
        self._stop = threading.Event()
        self._sockets: list[socket.socket] = []

    def _listen(self, name: str) -> socket.socket:
        path = self.ipc_dir / name
        path.unlink(missing_ok=True)  # a stale socket of a killed predecessor
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.bind(str(path))
        os.chmod(path, 0o600)
        sock.listen(64)
        self._sockets.append(sock)
        return sock

    def start(self) -> None:
        self.ipc_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
        halt_sock = self._listen(framing.HALT_SOCKET)
        command_sock = self._listen(framing.COMMAND_SOCKET)
        threading.Thread(
            target=self._accept, args=(halt_sock, self._halt_conn), name="halt", daemon=True
        ).start()
        threading.Thread(
            target=self._accept, args=(command_sock, self._serve), name="ipc-accept", daemon=True
        ).start()

    def close(self) -> None:
        self._stop.set()
        for sock in self._sockets:
            sock.close()

    def _accept(self, listener: socket.socket, serve: Callable[[socket.socket], None]) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = listener.accept()
            except OSError:
                return
            threading.Thread(target=serve, args=(conn,), name="ipc-conn", daemon=True).start()

    def _halt_conn(self, conn: socket.socket) -> None:
        """Lines of ``H<source>``: each halts the loop, then is acknowledged with one byte."""
        with conn, conn.makefile("rb") as lines, contextlib.suppress(OSError):
            for line in lines:
                if not line.startswith(framing.HALT_BYTE):
                    return
                source = line[1:].strip().decode("utf-8", "replace") or "web"
                try:
                    self._halt(source)
                finally:
                    conn.sendall(framing.HALT_ACK)

    def _serve(self, conn: socket.socket) -> None:
        with conn:
            try:
                while True:
                    request = framing.receive(conn)
                    name = str(request.get("op"))
                    if name == ops.SUBSCRIBE.name:
                        args = ops.decode_args(ops.SUBSCRIBE, request.get("args"))
                        self._stream(conn, args)
                        return
                    reply = self._dispatcher.dispatch(name, request.get("args", {}))
                    framing.send_reply(conn, reply.message, reply.blob)
            except (ConnectionError, OSError):
                return  # the web process went away; the loop goes on

    def _stream(self, conn: socket.socket, args: ops.SubscribeArgs) -> None:
        """Snapshots at ``hz`` and every new event (those after ``since_seq`` first), until
        the subscriber leaves."""
        period = 1.0 / min(max(args.hz, 1.0), _MAX_STREAM_HZ)
        source = self._source
        seq = source.last_seq() if args.since_seq is None else args.since_seq
        last_tick = -1
        while not self._stop.wait(period):
            events = source.events_since(seq)
            if events:
                seq = events[-1].seq
            snap = source.snapshot()
            if snap.tick == last_tick and not events:
                continue  # a halted virtual clock, or nothing new: send nothing
            last_tick = snap.tick
            framing.send(
                conn,
                {
                    "type": "state",
                    "epoch": source.epoch,
                    "info_version": source.info_version(),
                    "snapshot": codec.snapshot_to_wire(snap),
                    "events": [e.as_dict() for e in events],
                    "storage": source.storage(),
                    "twin": codec.twin_summary_to_wire(source.twin_summary()),
                },
            )
