"""The local transport between the web process and the stage process: sockets and frames.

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
from pathlib import Path
from typing import Any

import numpy as np

from sim.types import FloatArray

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
    sock.sendall(encode(message))


def encode(message: dict[str, Any]) -> bytes:
    """One frame: the length, then the message as UTF-8 JSON."""
    # NaN is a reading (a sensor that is absent or lost): both ends are Python's json.
    body = json.dumps(message, separators=(",", ":")).encode()
    if len(body) > MAX_FRAME:
        raise ProtocolError(f"message of {len(body)} bytes exceeds {MAX_FRAME}")
    return _HEADER.pack(len(body)) + body


def encode_reply(message: dict[str, Any], rows: FloatArray | None) -> bytes:
    """A reply and its binary part: the rows (float64, C order) in a frame of their own
    after the JSON, which names their shape (a recorder window is megabytes, which JSON
    would make slow to build and to read)."""
    if rows is None:
        return encode(message)
    data = np.ascontiguousarray(rows, dtype=np.float64)
    head = encode({**message, "blob": {"nbytes": data.nbytes, "shape": list(data.shape)}})
    return head + _HEADER.pack(data.nbytes) + data.tobytes()


def blob_size(message: dict[str, Any]) -> int:
    """The size of the binary frame that follows ``message`` (0: none follows)."""
    blob = message.get("blob")
    if blob is None:
        return 0
    n = int(blob["nbytes"])
    if not 0 <= n <= MAX_BLOB:
        raise ProtocolError(f"binary frame of {n} bytes exceeds {MAX_BLOB}")
    return n


def rows_from(message: dict[str, Any], data: bytes) -> FloatArray:
    """The binary part's rows, shaped as ``message`` says."""
    array: FloatArray = np.frombuffer(data, dtype=np.float64)
    return array.reshape(message["blob"]["shape"])


def send_reply(sock: socket.socket, message: dict[str, Any], rows: FloatArray | None) -> None:
    sock.sendall(encode_reply(message, rows))


def receive_reply(sock: socket.socket) -> tuple[dict[str, Any], FloatArray | None]:
    """A reply and its rows, if it has any."""
    message = receive(sock)
    n = blob_size(message)
    if "blob" not in message:
        return message, None
    (size,) = _HEADER.unpack(_read_exact(sock, _HEADER.size))
    if size != n:
        raise ProtocolError(f"binary frame of {size} bytes, announced {n}")
    return message, rows_from(message, _read_exact(sock, n))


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
