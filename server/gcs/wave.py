"""The controller's wave generator driving the three axes through one path, and its record.

A scan on a GCS controller runs on the controller's own servo clock: the path's actuator
targets are uploaded as one wave table per axis (``WAV t X|& PNT 1 n v…``, in lines of
at most ``LINE_BYTES``, writes of at most ``MAX_WRITE_BYTES`` each closed by ``ERR?``),
read back with ``GWD?`` and compared, then the recorder (``DRC``/``RTR``, trigger 0: the
generator starts the record) and the generators (``WSL``, ``WGC`` 1 cycle, ``WTR`` with
linear interpolation, ``WOS`` 0) are set up in one write, and ``WGO g 1 …`` starts all
three on the same servo cycle. ``#9`` says whether they still run; ``WGO g 0 …`` stops
them (the console's halt, #24, does too). The record is read back with ``DRR?`` in
chunks, never past what ``DRL?`` confirms.

Every call here is one bounded transaction on the shared ``Connection``, made by the
scan's thread between the control loop's ticks (which then command nothing: the loop is
passive while the generator owns the axes). The start is built under the link's send
lock and not sent once the console's emergency stop has latched.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from server.gcs.connection import MAX_WRITE_BYTES, Connection
from server.gcs.errors import GCSError, ProtocolError, controller_error
from server.gcs.framing import WAVE_BYTE, encode_command, parse_hex_mask, parse_int, parse_keyed
from server.gcs.recorder import parse_drr
from server.gcs.recording import Table
from sim.types import FloatArray

LINE_BYTES = 200  # a WAV line, well under the E-727's unpublished input buffer
READ_POINTS = 200  # rows per GWD?/DRR? transaction: a tick waits at most one of them
MATCH_UM = 2e-5  # GWD? must give back what was sent, to the upload's 10 pm resolution
DEFAULT_TABLE_POINTS = 65_536  # when WMS? is not answered: an assumption, said so
ERR_LINE = b"ERR?\n"


@dataclass(frozen=True)
class WaveFacts:
    """What the controller says of its wave generator: generators (``TWG?``, 0: none),
    points per table (``WMS?``) and how that was learnt."""

    generators: int
    table_points: int
    why: str

    def to_json(self) -> dict[str, object]:
        return {"generators": self.generators, "table_points": self.table_points, "why": self.why}


NO_WAVE = WaveFacts(0, 0, "not connected yet")


def learn_wave(link: Connection, sentinel: bytes, identity: Sequence[str]) -> WaveFacts:
    """``TWG?`` and ``WMS? 1``, probed (a firmware without them costs no timeout)."""
    twg, wms = link.probe([b"TWG?\n", b"WMS? 1\n"], sentinel, identity)
    if not twg.ok or twg.lines is None:
        return WaveFacts(0, 0, f"TWG? unanswered (error {twg.code}): no wave generator")
    generators = parse_int(twg.lines[0], "TWG?")
    if wms.ok and wms.lines is not None:
        points = parse_int(parse_keyed(wms.lines, ["1"])["1"], "WMS?")
        return WaveFacts(generators, points, "TWG? and WMS? answered")
    why = f"WMS? unanswered (error {wms.code}): {DEFAULT_TABLE_POINTS} points assumed"
    return WaveFacts(generators, DEFAULT_TABLE_POINTS, why)


def wave_lines(table: int, values: FloatArray, line_bytes: int = LINE_BYTES) -> list[bytes]:
    """The ``WAV`` lines writing ``values`` (µm) as table ``table``: the first starts it
    anew (``X``), the rest append (``&``); each a ``PNT`` segment from point 1."""
    points = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(points)):
        raise ValueError("a wave table must be finite")
    text = [f"{v:.5f}" for v in points.tolist()]
    lines: list[bytes] = []
    k = 0
    while k < len(text):
        head = f"WAV {table} {'&' if lines else 'X'} PNT 1 "
        chunk: list[str] = []
        size = len(head) + 8  # the count and the LF
        while k < len(text) and size + len(text[k]) + 1 <= line_bytes:
            chunk.append(text[k])
            size += len(text[k]) + 1
            k += 1
        if not chunk:
            raise ValueError(f"line_bytes {line_bytes} holds no value")
        lines.append(f"{head}{len(chunk)} {' '.join(chunk)}\n".encode("ascii"))
    return lines


def _writes(lines: list[bytes]) -> list[list[bytes]]:
    """Runs of lines of at most ``MAX_WRITE_BYTES`` (with the ``ERR?`` that closes each)."""
    runs: list[list[bytes]] = [[]]
    size = 0
    for line in lines:
        if runs[-1] and size + len(line) + len(ERR_LINE) > MAX_WRITE_BYTES:
            runs.append([])
            size = 0
        runs[-1].append(line)
        size += len(line)
    return runs


class WaveRun:
    """One path on the controller's generators 1-3 (axes in ``SAI?`` order), at ``rate_cycles``
    servo cycles per table point; see the module docstring. ``stopped`` is the console's
    emergency-stop latch, ``now_s`` its readings' clock."""

    def __init__(
        self,
        link: Connection,
        axes: tuple[str, str, str],
        servo_rate_hz: float,
        rate_cycles: int,
        stopped: Callable[[], bool],
        now_s: Callable[[], float],
    ) -> None:
        if not rate_cycles >= 1:
            raise ValueError("require rate_cycles >= 1")
        self.link, self.axes = link, axes
        self.servo_rate_hz = servo_rate_hz
        self.rate_cycles = rate_cycles
        self._stopped, self._now_s = stopped, now_s
        self.generators = ("1", "2", "3")

    @property
    def table_rate_hz(self) -> float:
        return self.servo_rate_hz / self.rate_cycles

    def _checked(self, lines: list[bytes]) -> None:
        """Send ``lines`` with ``ERR?`` after them; the controller's refusal raised."""
        code = parse_int(self.link.transact([*lines, ERR_LINE], 1)[0][0], "ERR?")
        if code:
            raise controller_error(code, lines[-1].decode("ascii", "replace").strip()[:80])

    def upload(
        self, targets_um: FloatArray, progress: Callable[[float], None] | None = None
    ) -> None:
        """Write column k of ``targets_um`` (n, 3) as wave table k + 1."""
        lines = [x for k in range(3) for x in wave_lines(k + 1, targets_um[:, k])]
        writes = _writes(lines)
        for i, chunk in enumerate(writes):
            self._checked(chunk)
            if progress is not None:
                progress((i + 1) / len(writes))

    def check(self, targets_um: FloatArray) -> float:
        """Read the tables back (``GWD?``); the largest difference (µm), ProtocolError past
        ``MATCH_UM`` or for a table of another length."""
        n = len(targets_um)
        back = np.empty((n, 3))
        for start in range(0, n, READ_POINTS):
            k = min(READ_POINTS, n - start)
            answer = self.link.query(encode_command("GWD?", [start + 1, k, 1, 2, 3]))
            rows = parse_drr(answer, 3).values
            if len(rows) != k:
                raise ProtocolError(f"GWD? {start + 1} {k}: {len(rows)} rows came back")
            back[start : start + k] = rows
        worst = float(np.max(np.abs(back - targets_um)))
        if worst > MATCH_UM:
            raise ProtocolError(f"GWD? gives back the wave tables off by up to {worst:.3g} µm")
        return worst

    def start(self, tables: Sequence[Table], record_cycles: int) -> float:
        """Set up the record and the generators, then start all three on one servo cycle;
        the console time the ``WGO`` reached the controller (mid round trip). FaultError
        semantics are the caller's: a latched stop raises ``GCSError`` and sends nothing."""
        gens = self.generators
        setup = [encode_command("DRC", [t.number, t.axis, t.option]) for t in tables]
        setup += [encode_command("RTR", [record_cycles]), encode_command("DRT", [0, 0, 0])]
        setup += [encode_command("WSL", [x for g in gens for x in (g, g)]),
                  encode_command("WGC", [x for g in gens for x in (g, 1)]),
                  encode_command("WTR", [0, self.rate_cycles, 1]),
                  encode_command("WOS", [x for g in gens for x in (g, 0)])]  # fmt: skip
        self._checked(setup)
        go = [encode_command("WGO", [x for g in gens for x in (g, 1)]), ERR_LINE]

        def build() -> tuple[list[bytes], int]:
            if self._stopped():
                raise GCSError("the console's stop has latched: the generator is not started")
            return go, 1

        t_send = self._now_s()
        answer = self.link.transact_built(build)
        t_recv = self._now_s()
        code = parse_int(answer[0][0], "ERR?")
        if code:
            raise controller_error(code, "WGO")
        return 0.5 * (t_send + t_recv)

    def running(self) -> bool:
        """``#9``: any of the three generators still running."""
        mask = parse_hex_mask(self.link.single_byte(WAVE_BYTE).decode("cp1252"), "#9")
        return bool(mask & 0b111)

    def stop(self) -> None:
        """``WGO g 0`` for the three: each axis holds where its generator stopped."""
        self._checked([encode_command("WGO", [x for g in self.generators for x in (g, 0)])])

    def wait_recorded(self, n_points: int, table: int, timeout_s: float) -> int:
        """``DRL?`` until ``n_points`` are recorded (or it stops growing); the count."""
        deadline = time.monotonic() + timeout_s
        count, last, since = 0, -1, time.monotonic()
        while True:
            answer = self.link.query(encode_command("DRL?", [table]))
            count = parse_int(parse_keyed(answer, [str(table)])[str(table)], "DRL?")
            if count >= n_points or time.monotonic() > deadline:
                return count
            if count != last:
                last, since = count, time.monotonic()
            elif time.monotonic() - since > 0.25:  # full, or the recorder stopped short
                return count
            time.sleep(0.01)

    def read_record(
        self, n_points: int, tables: Sequence[Table], progress: Callable[[float], None] | None
    ) -> tuple[FloatArray, float, tuple[str, ...]]:
        """``DRR?`` rows 1…n of ``tables``, in chunks: values (n, tables), sample time, names."""
        numbers = [t.number for t in tables]
        chunks: list[FloatArray] = []
        sample_time_s = math.nan
        names: tuple[str, ...] = ()
        for start in range(0, n_points, READ_POINTS):
            k = min(READ_POINTS, n_points - start)
            answer = self.link.query(encode_command("DRR?", [start + 1, k, *numbers]))
            data = parse_drr(answer, len(numbers))
            sample_time_s, names = data.sample_time_s, data.names
            chunks.append(data.values[:k])
            if progress is not None:
                progress((start + k) / n_points)
        values = np.concatenate(chunks) if chunks else np.empty((0, len(numbers)))
        if not (sample_time_s > 0 and math.isfinite(sample_time_s)) and n_points:
            raise ProtocolError(f"DRR?: SAMPLE_TIME {sample_time_s!r}")
        return values, sample_time_s, names
