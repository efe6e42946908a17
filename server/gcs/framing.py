"""GCS 2.0 framing: command lines out, multi-line answers in, and their parsing.

A command is one LF-terminated cp1252 line; an answer is one or more lines, each but the
last ending in space + LF. Single-byte commands (#5, #7, #24) are raw bytes without LF.
Nothing here touches a socket: ``AnswerBuffer`` is fed bytes and yields whole answers,
so the same code frames the client's reads and is unit-testable without I/O.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

from server.gcs.errors import ProtocolError

ENCODING = "cp1252"
LF = b"\n"
CONTINUATION = b" \n"

MOVING_BYTE = 5  # #5: hex bitmask of the moving axes
READY_BYTE = 7  # #7: 0xB1 ready, 0xB0 busy
WAVE_BYTE = 9  # #9: bitmask of running wave generators
STOP_BYTE = 24  # #24: stop all motion, no answer
SINGLE_BYTES = frozenset({MOVING_BYTE, READY_BYTE, WAVE_BYTE, STOP_BYTE})
READY = 0xB1
BUSY = 0xB0
MAX_LINE_BYTES = 65_536  # longer than any answer of ours: a runaway stream, not a reply
# All the lines of one answer: the largest we ask for (a recorder chunk, the help text) is
# tens of kB; a controller that keeps sending continuation lines is broken, not verbose.
MAX_ANSWER_BYTES = 4 * 1024 * 1024


def format_number(value: float) -> str:
    """A float as GCS arguments carry it: fixed point, 1e-6 µm resolution, finite only."""
    if not math.isfinite(value):
        raise ValueError(f"a GCS argument must be finite, got {value!r}")
    return f"{value:.6f}"


def encode_command(mnemonic: str, args: Iterable[object] = ()) -> bytes:
    """One command line: mnemonic and space-separated arguments, LF-terminated, cp1252."""
    parts = [mnemonic]
    for a in args:
        parts.append(format_number(a) if isinstance(a, float) else str(a))
    line = " ".join(parts)
    if "\n" in line or "\r" in line:
        raise ValueError(f"a GCS command is one line: {line!r}")
    return line.encode(ENCODING) + LF


class AnswerBuffer:
    """Bytes from the controller in, complete answers (lists of lines) out."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._lines: list[bytes] = []
        self._held = 0  # bytes of the unfinished answer's complete lines
        self.last_raw = b""  # the bytes of the last answer given back, as received

    def feed(self, data: bytes) -> None:
        self._buf += data

    def clear(self) -> None:
        self._buf.clear()
        self._lines.clear()
        self._held = 0

    def pending(self) -> bool:
        """True when bytes of an unfinished answer are held."""
        return bool(self._buf) or bool(self._lines)

    def next_answer(self) -> list[str] | None:
        """The next complete answer, or None until its last line has arrived."""
        while True:
            end = self._buf.find(LF)
            if end < 0:
                if len(self._buf) > MAX_LINE_BYTES:
                    raise ProtocolError(f"answer line longer than {MAX_LINE_BYTES} bytes")
                return None
            line = bytes(self._buf[: end + 1])
            del self._buf[: end + 1]
            self._lines.append(line)
            self._held += len(line)
            if self._held > MAX_ANSWER_BYTES:
                self.clear()
                raise ProtocolError(f"an answer longer than {MAX_ANSWER_BYTES} bytes")
            if not line.endswith(CONTINUATION):
                raw, self._lines, self._held = self._lines, [], 0
                self.last_raw = b"".join(raw)
                return [r[:-1].decode(ENCODING, errors="replace").rstrip(" ") for r in raw]

    def next_raw_line(self) -> bytes | None:
        """The next LF-terminated line as bytes (the answer of #7 is a raw byte + LF)."""
        end = self._buf.find(LF)
        if end < 0:
            return None
        line = bytes(self._buf[: end + 1])
        del self._buf[: end + 1]
        return line


def split_key_value(line: str) -> tuple[str, str]:
    """``key=value`` (per-axis answers: ``1=5.0e+00``; SPA?: ``1 0x07000900=0.02``)."""
    key, sep, value = line.partition("=")
    if not sep:
        raise ProtocolError(f"expected key=value, got {line!r}")
    return key.strip(), value.strip()


def parse_keyed(lines: Sequence[str], keys: Sequence[str]) -> dict[str, str]:
    """Per-key answers, checked to be exactly the keys asked, in the order asked."""
    pairs = [split_key_value(line) for line in lines]
    got = [k for k, _ in pairs]
    if got != list(keys):
        raise ProtocolError(f"asked for {list(keys)}, the answer names {got}")
    return dict(pairs)


def parse_float(text: str, what: str) -> float:
    """A number of an answer; ``nan`` is kept (a probe can read NaN), garbage is not."""
    try:
        return float(text)
    except ValueError:
        raise ProtocolError(f"{what}: not a number: {text!r}") from None


def parse_bool(text: str, what: str) -> bool:
    if text not in ("0", "1"):
        raise ProtocolError(f"{what}: expected 0 or 1, got {text!r}")
    return text == "1"


def parse_int(text: str, what: str) -> int:
    try:
        return int(text.strip())
    except ValueError:
        raise ProtocolError(f"{what}: not an integer: {text!r}") from None


def parse_hex_mask(text: str, what: str) -> int:
    """The #5 answer: hex digits, with or without ``0x`` (GCS.md leaves the prefix open)."""
    t = text.strip()
    try:
        return int(t, 16)
    except ValueError:
        raise ProtocolError(f"{what}: not a hex bitmask: {text!r}") from None
