"""One serialised TCP connection to a GCS 2.0 controller.

Every request/answer transaction holds ``_io_lock``, so the connection is shared safely
by threads and answers never interleave. Sending takes a second, short ``_send_lock``
only around ``sendall``: the out-of-band stop (#24, no answer) needs that lock alone, so
it goes out at once even while another thread is blocked reading an answer.

A transaction may carry several lines at once (pipelining: set commands and queries back
to back, then their answers in order); it costs one round trip, not one per line. A query
that gets no answer in time (an unknown query, a dropped answer) is followed by ``ERR?``:
a stored error becomes its typed exception, none an ``AnswerTimeoutError``; an answer
that then fails to parse means the stream is out of step, and the link is closed.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NoReturn

from server.gcs.errors import AnswerTimeoutError, LinkError, ProtocolError, controller_error
from server.gcs.framing import (
    READY_BYTE,
    SINGLE_BYTES,
    STOP_BYTE,
    AnswerBuffer,
    encode_command,
    parse_int,
)

log = logging.getLogger(__name__)
ERR_QUERY = b"ERR?\n"
_RECV_BYTES = 65_536
# The most one write of a probe carries: a controller's input buffer is finite (an
# overrun is error 3 and lost commands) and its size is not published.
MAX_WRITE_BYTES = 512


def parse_address(address: str, default_port: int = 50000) -> tuple[str, int]:
    """``HOST:PORT`` (or ``HOST``, port 50000) as a (host, port) pair; IPv6 in brackets."""
    text = address.strip()
    if not text:
        raise ValueError("empty controller address")
    if text.startswith("["):
        host, _, rest = text[1:].partition("]")
        port_text = rest[1:] if rest.startswith(":") else ""
    elif text.count(":") == 1:
        host, _, port_text = text.partition(":")
    else:
        host, port_text = text, ""
    if not host:
        raise ValueError(f"no host in controller address {address!r}")
    if not port_text:
        return host, default_port
    if not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
        raise ValueError(f"bad port in controller address {address!r}")
    return host, int(port_text)


@dataclass(frozen=True)
class Probed:
    """A query sent with ``ERR?`` behind it: its answer (None when it got none), the error
    code ``ERR?`` read after it, and the answer's bytes as they arrived (b"" when none)."""

    command: str
    lines: tuple[str, ...] | None
    code: int
    raw: bytes

    @property
    def ok(self) -> bool:
        return self.lines is not None and self.code == 0


def _chunks(items: list[bytes], limit: int) -> list[list[bytes]]:
    """Consecutive runs of ``items`` of at most ``limit`` bytes each (one item at least)."""
    runs: list[list[bytes]] = []
    size = limit + 1
    for item in items:
        if size + len(item) > limit:
            runs.append([])
            size = 0
        runs[-1].append(item)
        size += len(item)
    return runs


def _readable(command: bytes) -> str:
    """The lines of a write as one readable string: ``MOV 1 5; POS? 1 2 3``."""
    text = command.decode("cp1252", errors="replace")
    return "; ".join(line.strip() for line in text.split("\n") if line.strip())


class Connection:
    """A GCS 2.0 link over TCP; ``connect()`` does the I/O, never the constructor."""

    def __init__(self, host: str, port: int = 50000, timeout_s: float = 2.0) -> None:
        if not timeout_s > 0:
            raise ValueError("require timeout_s > 0")
        self.host = host
        self.port = port
        self.timeout_s = timeout_s
        self.drain_s = min(0.05, timeout_s / 4)  # late bytes discarded before ERR?
        self._sock: socket.socket | None = None
        self._buf = AnswerBuffer()
        self._io_lock = threading.Lock()
        self._send_lock = threading.Lock()
        self.round_trips = 0  # transactions that waited for an answer

    # ----- the link -----
    @property
    def connected(self) -> bool:
        return self._sock is not None

    @property
    def last_raw(self) -> bytes:
        """The bytes of the last answer read, as they arrived (the survey keeps them)."""
        return self._buf.last_raw

    def connect(self) -> None:
        """Open the TCP link (TCP_NODELAY, timeouts); raises ``LinkError``."""
        self.close()
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.timeout_s)
        except OSError as exc:
            raise LinkError(
                f"cannot reach the controller at {self.host}:{self.port}: {exc}"
            ) from exc
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(self.timeout_s)
        with self._io_lock:
            self._buf.clear()
            self._sock = sock

    def close(self) -> None:
        """Close the link (idempotent, from any thread)."""
        sock, self._sock = self._sock, None
        if sock is None:
            return
        with contextlib.suppress(OSError):
            sock.shutdown(socket.SHUT_RDWR)
        sock.close()

    def _live(self) -> socket.socket:
        sock = self._sock
        if sock is None:
            raise LinkError(f"not connected to {self.host}:{self.port}")
        return sock

    def _broken(self, why: str) -> LinkError:
        self.close()
        return LinkError(f"link to {self.host}:{self.port} lost: {why}")

    # ----- sending -----
    def _send(self, data: bytes | Callable[[], bytes]) -> None:
        """Write under the send lock; a callable builds the bytes while the lock is held."""
        sock = self._live()
        with self._send_lock:
            payload = data() if callable(data) else data
            try:
                sock.sendall(payload)
            except OSError as exc:
                raise self._broken(str(exc)) from exc

    def stop_all(self, before: Callable[[], None] | None = None) -> None:
        """#24: stop all motion now, out of band (no answer; leaves error 10).

        ``before`` runs under the send lock just before the byte goes out: a caller's
        latch set there is ordered against any ``transact_built`` write.
        """

        def payload() -> bytes:
            if before is not None:
                before()
            return bytes([STOP_BYTE])

        self._send(payload)

    # ----- transactions -----
    def write(self, lines: Sequence[bytes]) -> None:
        """Send set commands (no answer is read; errors stay stored for ``ERR?``)."""
        with self._io_lock:
            self._send(b"".join(lines))

    def transact(self, lines: Sequence[bytes], n_answers: int) -> list[list[str]]:
        """Send ``lines`` in one write, then read ``n_answers`` answers in order."""
        return self.transact_built(lambda: (lines, n_answers))

    def transact_built(self, build: Callable[[], tuple[Sequence[bytes], int]]) -> list[list[str]]:
        """As ``transact``, with the lines and the number of answers they get built by
        ``build`` under the send lock (so a latch set in ``stop_all`` is ordered with it)."""
        sent: list[tuple[bytes, int]] = []

        def payload() -> bytes:
            lines, n = build()
            sent.append((b"".join(lines), n))
            return sent[0][0]

        with self._io_lock:
            self._send(payload)
            self.round_trips += 1
            return self._read_answers(sent[0][1], sent[0][0])

    def probe(
        self, queries: Sequence[bytes], sentinel: bytes, sentinel_answer: Sequence[str]
    ) -> list[Probed]:
        """Ask queries that may not exist, pipelined and without waiting out a timeout.

        Each query goes out as ``query, ERR?, sentinel``; the sentinel is a query whose
        answer is known (``*IDN?``, asked before). A query that answered gives three
        answers (its own, ``ERR?``'s, the sentinel's), one that did not gives two; the
        second answer being the sentinel's tells which, since an ``ERR?`` answer (an
        integer) is never the sentinel's. A stream that fits neither is out of step: the
        link is closed (``LinkError``). Writes hold at most ``MAX_WRITE_BYTES``, so a long
        list never overruns a controller's input buffer: a round trip per write."""
        known = list(sentinel_answer)
        out: list[Probed] = []
        for chunk in _chunks([q + ERR_QUERY + sentinel for q in queries], MAX_WRITE_BYTES):
            asked = queries[len(out) : len(out) + len(chunk)]
            with self._io_lock:
                self._send(b"".join(chunk))
                self.round_trips += 1
                try:
                    out += [self._read_probed(q, known) for q in asked]
                except TimeoutError:
                    raise self._broken("no answer to a probe within the timeout") from None
                except ProtocolError as exc:
                    raise self._broken(str(exc)) from exc
        return out

    def _read_probed(self, query: bytes, sentinel: list[str]) -> Probed:
        command = _readable(query) if query[-1:] == b"\n" else f"#{query[0]}"
        first = self._read_plain_answer()
        raw = self._buf.last_raw
        second = self._read_plain_answer()
        if second == sentinel:  # no answer: the first was ERR?'s
            return Probed(command, None, parse_int(first[0], "ERR?"), b"")
        if self._read_plain_answer() != sentinel:
            raise ProtocolError(f"answers out of step after {command!r}")
        return Probed(command, tuple(first), parse_int(second[0], "ERR?"), raw)

    def query(self, line: bytes) -> list[str]:
        """One query, one answer (its lines)."""
        return self.transact([line], 1)[0]

    def single_byte(self, code: int) -> bytes:
        """A single-byte query (#5, #7, #9): the raw answer line, LF stripped."""
        if code not in SINGLE_BYTES or code == STOP_BYTE:
            raise ValueError(f"#{code} is not a single-byte query")
        with self._io_lock:
            self._send(bytes([code]))
            self.round_trips += 1
            deadline = time.monotonic() + self.timeout_s
            try:
                while (line := self._buf.next_raw_line()) is None:
                    self._recv(deadline)
            except TimeoutError:
                self._after_timeout(f"#{code}")
            return line[:-1].rstrip(b" ")

    def ready(self) -> bool:
        """#7: True when the controller answers 0xB1 (ready)."""
        return self.single_byte(READY_BYTE) == bytes([0xB1])

    def error_code(self) -> int:
        """``ERR?``: the stored error (0 for none); reading it clears it."""
        return parse_int(self.query(ERR_QUERY)[0], "ERR?")

    def command(self, mnemonic: str, args: Sequence[object] = ()) -> None:
        """A set command followed by ``ERR?`` in the same write: one round trip, checked."""
        line = encode_command(mnemonic, args)
        code = parse_int(self.transact([line, ERR_QUERY], 1)[0][0], "ERR?")
        if code:
            raise controller_error(code, line.decode("cp1252").strip())

    # ----- reading -----
    def _recv(self, deadline: float) -> None:
        """Read what has arrived into the buffer; TimeoutError at the deadline."""
        sock = self._live()
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError
        sock.settimeout(remaining)
        try:
            data = sock.recv(_RECV_BYTES)
        except TimeoutError:
            raise
        except OSError as exc:  # reset, or closed under us by another thread
            raise self._broken(str(exc)) from exc
        if not data:
            raise self._broken("closed by the controller")
        self._buf.feed(data)

    def _read_answers(self, n: int, command: bytes) -> list[list[str]]:
        answers: list[list[str]] = []
        deadline = time.monotonic() + self.timeout_s
        try:
            while len(answers) < n:
                answer = self._buf.next_answer()
                if answer is None:
                    self._recv(deadline)
                else:
                    answers.append(answer)
        except TimeoutError:
            self._after_timeout(_readable(command))
        except ProtocolError as exc:
            raise self._broken(str(exc)) from exc
        return answers

    def _after_timeout(self, command: str) -> NoReturn:
        """No answer in time: discard late bytes, ask ``ERR?``, raise what it says."""
        self._drain()
        try:
            self._send(ERR_QUERY)
            self.round_trips += 1
            lines = self._read_plain_answer()
            code = parse_int(lines[0], "ERR?")
        except (TimeoutError, ProtocolError) as exc:
            raise self._broken(f"no trustworthy answer after a timeout on {command!r}") from exc
        if code:
            raise controller_error(code, command)
        raise AnswerTimeoutError(command, self.timeout_s)

    def _read_plain_answer(self) -> list[str]:
        deadline = time.monotonic() + self.timeout_s
        while (answer := self._buf.next_answer()) is None:
            self._recv(deadline)
        return answer

    def _drain(self) -> None:
        deadline = time.monotonic() + self.drain_s
        try:
            while True:
                self._recv(deadline)
        except TimeoutError:
            pass
        self._buf.clear()
