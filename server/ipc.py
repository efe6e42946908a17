"""The local transport between the web process and the stage process.

Unix stream sockets in a private directory (mode 0700): ``stage.sock`` carries commands
(one JSON request, one JSON reply, on as many connections as there are concurrent
callers) and the snapshot stream (a connection that subscribes receives snapshots and
events at the rate it asked for); ``halt.sock`` carries only halts: one byte in, one
byte back, served by a thread that does nothing else, so a halt never queues behind
commands or a busy web process. Frames are a 4-byte big-endian length and UTF-8 JSON.
JSON, not pickle: nothing received can execute code, even from a confused peer.
"""

from __future__ import annotations

import json
import socket
import struct
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from server.events import Event
from server.loop_state import ControlError
from server.snapshot import LoopStats, StateSnapshot
from server.stages import (
    DeviceError,
    FaultError,
    LimitError,
    NotConnectedError,
    SettleTimeoutError,
    StageError,
)
from server.store import StorageError
from sim.types import FloatArray, Pose
from sim.workspace import Violation

COMMAND_SOCKET = "stage.sock"
HALT_SOCKET = "halt.sock"
HALT_BYTE = b"H"
HALT_ACK = b"K"
MAX_FRAME = 4 * 1024 * 1024  # a run's record is the largest message; anything bigger is a bug
MAX_BLOB = 256 * 1024 * 1024  # a whole recorder ring is ~17 MB
_HEADER = struct.Struct(">I")


class ProtocolError(ConnectionError):
    """The peer sent something that is not a frame of this protocol."""


def send(sock: socket.socket, message: dict[str, Any]) -> None:
    # NaN is a reading (a sensor that is absent or lost): both ends are Python's json.
    body = json.dumps(message, separators=(",", ":")).encode()
    if len(body) > MAX_FRAME:
        raise ProtocolError(f"message of {len(body)} bytes exceeds {MAX_FRAME}")
    sock.sendall(_HEADER.pack(len(body)) + body)


@dataclass(frozen=True)
class Blob:
    """A reply with a binary part: ``meta`` as JSON, then ``array``'s bytes as their own frame
    (float64, C order: a recorder window is megabytes, which JSON would make slow to build)."""

    meta: dict[str, Any]
    array: FloatArray


def send_blob(sock: socket.socket, blob: Blob) -> None:
    data = np.ascontiguousarray(blob.array, dtype=np.float64)
    meta = {**blob.meta, "shape": list(data.shape)}
    send(sock, {"ok": True, "result": meta, "blob": data.nbytes})
    sock.sendall(_HEADER.pack(data.nbytes) + data.tobytes())


def receive_blob(sock: socket.socket, meta: dict[str, Any]) -> FloatArray:
    (n,) = _HEADER.unpack(_read_exact(sock, _HEADER.size))
    if n > MAX_BLOB:
        raise ProtocolError(f"binary frame of {n} bytes exceeds {MAX_BLOB}")
    array: FloatArray = np.frombuffer(_read_exact(sock, n), dtype=np.float64)
    return array.reshape(meta["shape"])


def _read_exact(sock: socket.socket, n: int) -> bytes:
    chunks, left = [], n
    while left:
        chunk = sock.recv(left)
        if not chunk:
            raise ConnectionError("the peer closed the connection")
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def receive(sock: socket.socket) -> dict[str, Any]:
    (n,) = _HEADER.unpack(_read_exact(sock, _HEADER.size))
    if n > MAX_FRAME:
        raise ProtocolError(f"frame of {n} bytes exceeds {MAX_FRAME}")
    message = json.loads(_read_exact(sock, n))
    if not isinstance(message, dict):
        raise ProtocolError("a frame must hold a JSON object")
    return message


def connect(path: Path, timeout_s: float | None = None) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(timeout_s)
    try:
        sock.connect(str(path))
    except OSError:
        sock.close()
        raise
    return sock


# --- what crosses: snapshots, events, errors ----------------------------------------------


_SNAPSHOT_FIELDS = tuple(f.name for f in fields(StateSnapshot))
_STATS_FIELDS = tuple(f.name for f in fields(LoopStats))


def snapshot_to_wire(s: StateSnapshot) -> dict[str, Any]:
    """A flat dict (named tuples go out as JSON arrays): ``asdict`` copies deeply and costs
    ~0.4 ms a snapshot, held inside the stage process 100 times a second."""
    out = {name: getattr(s, name) for name in _SNAPSHOT_FIELDS}
    out["stats"] = {name: getattr(s.stats, name) for name in _STATS_FIELDS}
    return out


def _triple(v: Any) -> tuple[float, float, float] | None:
    return None if v is None else (float(v[0]), float(v[1]), float(v[2]))


def _pose(v: Any) -> Pose | None:
    return None if v is None else Pose(float(v[0]), float(v[1]), float(v[2]))


def _flags(v: Any) -> tuple[bool, bool, bool]:
    return (bool(v[0]), bool(v[1]), bool(v[2]))


def snapshot_from_wire(d: dict[str, Any]) -> StateSnapshot:
    setpoint = _pose(d["setpoint"])
    target, strain, voltage = (
        _triple(d["target_um"]),
        _triple(d["strain_um"]),
        _triple(d["voltage_v"]),
    )
    if setpoint is None or target is None or strain is None or voltage is None:
        raise ProtocolError("a snapshot lacks its setpoint, targets, gauges or voltages")
    return StateSnapshot(
        **{
            **d,
            "setpoint": setpoint,
            "measured": _pose(d["measured"]),
            "probe_um": _triple(d["probe_um"]),
            "true": _pose(d["true"]),
            "target_um": target,
            "strain_um": strain,
            "voltage_v": voltage,
            "true_l_um": _triple(d["true_l_um"]),
            "on_target_axes": _flags(d["on_target_axes"]),
            "saturated": _flags(d["saturated"]),
            "stats": LoopStats(**d["stats"]),
        }
    )


def event_from_wire(d: dict[str, Any]) -> Event:
    return Event(int(d["seq"]), float(d["wall_s"]), str(d["kind"]), str(d["source"]), d["data"])


_ERRORS: dict[str, type[Exception]] = {
    cls.__name__: cls
    for cls in (
        StageError, LimitError, FaultError, NotConnectedError, SettleTimeoutError, ControlError,
        StorageError, ValueError,
    )
}  # fmt: skip


def error_to_wire(exc: Exception) -> dict[str, Any]:
    """A refusal as data; anything that is not a StageError or ValueError is a bug, sent as such."""
    out: dict[str, Any] = {"type": type(exc).__name__, "message": str(exc)}
    if isinstance(exc, LimitError):
        out["violations"] = [asdict(v) for v in exc.violations]
    if isinstance(exc, DeviceError):
        out.update(code=exc.code, text=exc.text, command=exc.command)
    return out


def error_from_wire(d: dict[str, Any]) -> Exception:
    kind, message = d.get("type", ""), str(d.get("message", ""))
    if kind == "LimitError":
        return LimitError(message, tuple(Violation(**v) for v in d.get("violations", ())))
    if kind == "DeviceError":
        return DeviceError(int(d["code"]), str(d["text"]), str(d.get("command", "")))
    if kind in _ERRORS:
        return _ERRORS[kind](message)
    return RuntimeError(f"the stage process failed: {kind}: {message}")
