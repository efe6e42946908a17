"""One move recorded by the controller's own data recorder, as lines riding on ticks.

No I/O here: the backend asks a ``Recording`` for the lines to add to a tick's write and
hands it the answers, so arming and reading never cost a transaction of their own.

- Arming goes in the write that carries the move's ``MOV``, before it: ``DRC`` per table,
  ``RTR``, ``DRT 0 <trigger> 0``, then ``ERR?`` so a refused recorder setting fails the
  record, never the move. The trigger is chosen at connect from ``HDR?``
  (``server.gcs.firmware.choose_trigger``): 6 (the next position-changing command, once)
  makes the ``MOV`` itself start the record, at the servo cycle the target changed; 4 (at
  once) starts it at the ``DRT`` line, a few lines before that ``MOV``. Trigger 1 would
  restart the record at the ``MOV`` of every later tick and is never used. When no
  ``MOV`` goes out within a few ticks of the move's admission (it commanded no change, or
  a stop latched), it arms with trigger 4.
- The record's length: from that command to the first tick whose ``ONT?`` is true on all
  axes, plus a margin, at most ``longest_s`` (as the console recorder cuts a move). Only
  ticks after the move's own targets went out count (the commanded targets within
  ``REACHED_UM`` of the move's feed-forward ones): a record armed by an earlier ``MOV``
  (a closed-loop correction in the tick before, a stalled request thread) still covers
  the move.
- Reading starts after that end: one ``DRR? offset n tables`` of at most ``chunk_points``
  rows per tick, and ``DRL?`` (points recorded so far) with it, already during the margin.
  A ``DRR?`` never asks past what ``DRL?`` has confirmed: a controller answers nothing to
  a read beyond its record, which would cost the tick a whole timeout.
"""

from __future__ import annotations

import itertools
import math
import threading
from dataclasses import dataclass

import numpy as np

from server.gcs.errors import GCSError, ProtocolError, error_text
from server.gcs.firmware import (
    OPTION_COMMANDED,
    OPTION_GAUGE,
    OPTION_VOLTAGE,
    TRIGGER_AT_ONCE,
    TRIGGER_NEXT_MOVE,
)
from server.gcs.framing import encode_command, parse_int, parse_keyed
from server.gcs.recorder import parse_drr
from sim.types import FloatArray

# Whole signals (all three axes) in this order, as many as the controller's tables hold:
# the gauge is the step response itself, the voltage shows saturation the console cannot
# see between its ticks, and the commanded position the console already knows it sent.
SIGNALS = (("gauge", OPTION_GAUGE, "um"), ("voltage", OPTION_VOLTAGE, "v"),
           ("commanded", OPTION_COMMANDED, "um"))  # fmt: skip
STOPPED = 10
ERR_LINE = b"ERR?\n"
REACHED_UM = 1.0  # commanded targets this close to the move's: its command has gone out
_ONT_LAG_TICKS = 3  # ticks after which an ONT? never false means a move within tolerance
_STALLED_S = 0.25  # DRL? unchanged this long, everything read: the recorder memory is full


@dataclass(frozen=True)
class Table:
    """One recorder table: ``option`` of ``axis``, delivered as column ``name``."""

    number: int
    axis: str
    option: int
    name: str


def plan_tables(
    axes: tuple[str, ...], n_tables: int, options: frozenset[int] | None = None
) -> tuple[Table, ...]:
    """The tables to record, whole signals in ``SIGNALS`` order while they fit, of the
    record ``options`` the firmware has (all of ``SIGNALS`` when not given)."""
    out: list[Table] = []
    for signal, option, unit in SIGNALS:
        if options is not None and option not in options:
            continue
        if len(out) + len(axes) > n_tables:
            break
        for k, axis in enumerate(axes, start=1):
            out.append(Table(len(out) + 1, axis, option, f"{signal}_{k}_{unit}"))
    return tuple(out)


@dataclass(frozen=True)
class Settings:
    """How a record is taken: rate, length, chunking, and how long arming may wait."""

    rate_cycles: int | None = None  # RTR; None: planned from TNR? and the servo cycle
    chunk_points: int = 64  # rows per DRR? at most (one per tick)
    min_chunk_points: int = 8  # and at least, however slow the chunk ticks are
    margin_s: float = 0.02  # past on target, as the console recorder's move trace
    longest_s: float = 2.0
    arm_within_ticks: int = 5  # ticks a request waits for a MOV before it arms at once


_tickets = itertools.count(1)


class Recording:
    """The state of one record; the loop thread drives it, any thread reads ``view()``."""

    def __init__(
        self,
        tables: tuple[Table, ...],
        servo_rate_hz: float,
        settings: Settings,
        tick_budget_s: float = math.inf,
        trigger: int = TRIGGER_NEXT_MOVE,
        rate_cycles: int = 1,
    ) -> None:
        if not tables:
            raise ValueError("a recording needs at least one table")
        if not rate_cycles >= 1:
            raise ValueError("require rate_cycles >= 1")
        self.trigger = trigger  # armed with the move's MOV (6, or 4 just before it)
        self.rate_cycles = rate_cycles  # RTR: a point every rate_cycles servo cycles
        # A tick carrying a chunk that takes longer than the budget halves the chunk; one
        # under half of it doubles it again (up to chunk_points): a tick with a chunk
        # stays within the loop's period on a controller whose DRR? speed nobody measured.
        self.tick_budget_s = tick_budget_s
        self.chunk = settings.chunk_points
        self.ticket = next(_tickets)
        self.tables = tables
        self.settings = settings
        self.expected_rate_hz = servo_rate_hz / rate_cycles
        self.lock = threading.Lock()
        self.move_id: int | None = None
        self.targets_um: tuple[float, float, float] | None = None  # the move's feed-forward
        self.state = "pending"
        self.error: str | None = None
        self.rate_hz = math.nan
        self.t0_s = math.nan
        self.t0_uncertainty_s = math.nan
        self.sources: tuple[str, ...] = ()
        self.points = 0
        self._chunks: list[FloatArray] = []
        self.read = 0  # rows read so far
        self._ticks_waited = 0
        self._ticks_armed = 0  # ticks read since (and with) the arming one
        self._left_target = False  # ONT? has been false on some axis since the command
        self._end_s: float | None = None  # on target plus the margin, or t0 + longest
        self._confirmed = 0  # points DRL? says are recorded
        self._confirmed_at_s = math.nan
        self._arming = False  # this tick's write carries the arm lines
        self._asked: tuple[int, int] | None = None  # this tick's DRR? (offset, n)
        self._asked_count = False  # this tick's write carries DRL?
        self.cancelled = False

    # ----- any thread -----
    @property
    def busy(self) -> bool:
        return self.state in ("pending", "armed", "reading")

    def view(self) -> tuple[str, float, float, float, tuple[str, ...], FloatArray, int, str | None]:
        with self.lock:
            values = (
                np.concatenate(self._chunks) if self._chunks else np.empty((0, len(self.tables)))
            )
            return (self.state, self.rate_hz, self.t0_s, self.t0_uncertainty_s, self.sources,
                    values, self.points, self.error)  # fmt: skip

    def fail(self, why: str) -> None:
        with self.lock:
            if self.busy:
                self.state, self.error = "failed", why

    def cancel(self) -> None:
        with self.lock:
            self.cancelled = True
            if self.busy:
                self.state = "cancelled"

    # ----- the loop thread: lines for this tick's write -----
    def arm_lines(self, with_move: bool) -> list[bytes]:
        """The arm lines (ending in ``ERR?``) when this tick arms; called under the send
        lock, with ``with_move`` when the write carries a ``MOV`` after them."""
        self._arming = False
        if self.state != "pending":
            return []
        if self.move_id is not None:  # counted from the move's admission, not the request's
            self._ticks_waited += 1
        if not with_move and self._ticks_waited <= self.settings.arm_within_ticks:
            return []
        self._arming = True
        trigger = self.trigger if with_move else TRIGGER_AT_ONCE
        lines = [encode_command("DRC", [t.number, t.axis, t.option]) for t in self.tables]
        lines.append(encode_command("RTR", [self.rate_cycles]))
        lines.append(encode_command("DRT", [0, trigger, 0]))
        return [*lines, ERR_LINE]

    def read_lines(self, now_s: float) -> list[bytes]:
        """The ``DRR?``/``DRL?`` queries this tick carries (after its own queries)."""
        self._asked, self._asked_count = None, False
        if self.state == "armed" and self._end_s is not None and now_s >= self._end_s:
            with self.lock:
                self.state = "reading"
                self.points = self._points(self.expected_rate_hz)
            self._confirmed_at_s = now_s
        if self.state == "armed" and self._end_s is not None:
            # On target, waiting out the margin: learn the count, so the first reading
            # tick already carries a chunk.
            self._asked_count = True
            return [encode_command("DRL?", [self.tables[0].number])]
        if self.state != "reading":
            return []
        lines: list[bytes] = []
        n = min(self.chunk, self._confirmed - self.read, self.points - self.read)
        if n > 0:
            tables = [t.number for t in self.tables]
            self._asked = (self.read + 1, n)
            lines.append(encode_command("DRR?", [self.read + 1, n, *tables]))
        if self._asked is None or self.read + n < self.points:
            self._asked_count = True
            lines.append(encode_command("DRL?", [self.tables[0].number]))
        return lines

    @property
    def n_arm_answers(self) -> int:
        return int(self._arming)

    @property
    def n_read_answers(self) -> int:
        return int(self._asked is not None) + int(self._asked_count)

    # ----- the loop thread: what came back -----
    def took_arm(self, answers: list[list[str]], t_send_s: float, t_recv_s: float,
                 stop_due: bool) -> bool:  # fmt: skip
        """The arm's ``ERR?``; True when it was the error 10 our own stop left (consumed)."""
        if not self._arming:
            return False
        self._arming = False
        code = parse_int(answers[0][0], "ERR?")
        consumed = code == STOPPED and stop_due
        with self.lock:
            if self.state != "pending":  # cancelled while on the wire
                return consumed
            if code and not consumed:
                self.state = "failed"
                self.error = f"the controller refused its recorder set-up: error {code}: " + (
                    error_text(code)
                )
                return False
            self.state = "armed"
            # The MOV reached the controller between the write and the answer.
            self.t0_s = 0.5 * (t_send_s + t_recv_s)
            self.t0_uncertainty_s = 0.5 * (t_recv_s - t_send_s)
        return consumed

    def took_readings(
        self,
        t_recv_s: float,
        on_target: bool,
        commanded_um: tuple[float, float, float] | None = None,
    ) -> None:
        """This tick's ``ONT?``: all true ends the record (plus the margin), once the axes
        have been seen off target since the command or ``_ONT_LAG_TICKS`` ticks have
        passed; never the arming tick's own, which a controller may answer before its
        servo has taken the new target."""
        if self.state != "armed" or self._end_s is not None:
            return
        want = self.targets_um
        if want is not None and (
            commanded_um is None
            or any(abs(c - w) > REACHED_UM for c, w in zip(commanded_um, want, strict=True))
        ):
            if t_recv_s >= self.t0_s + self.settings.longest_s:
                self._end_s = self.t0_s + self.settings.longest_s
            return  # the move's own command has not gone out yet
        self._ticks_armed += 1
        self._left_target = self._left_target or not on_target
        longest = self.t0_s + self.settings.longest_s
        counts = self._ticks_armed > 1 and (self._left_target or self._ticks_armed > _ONT_LAG_TICKS)
        if on_target and counts:
            self._end_s = min(t_recv_s + self.settings.margin_s, longest)
        elif t_recv_s >= longest:
            self._end_s = longest

    def took_reads(self, answers: list[list[str]], now_s: float, tick_s: float) -> None:
        """The ``DRR?`` chunk and the ``DRL?`` count of a tick whose round trip took ``tick_s``."""
        k = 0
        try:
            if self._asked is not None:
                self._take_chunk(answers[k])
                k += 1
                self._adapt(tick_s)
            if self._asked_count:
                key = str(self.tables[0].number)
                count = parse_int(parse_keyed(answers[k], [key])[key], "DRL?")
                if count != self._confirmed:
                    self._confirmed, self._confirmed_at_s = count, now_s
                elif self.read >= count and now_s - self._confirmed_at_s > _STALLED_S:
                    if count == 0:
                        raise ProtocolError(f"DRL? stays 0 for {_STALLED_S} s: nothing recorded")
                    with self.lock:  # the recorder stopped short: its memory is full
                        self.points = min(self.points, count)
        except GCSError as exc:
            self.fail(f"the controller's record could not be read: {exc}")
            return
        finally:
            self._asked, self._asked_count = None, False
        with self.lock:
            if self.state == "reading" and self.read >= self.points:
                self.state = "complete"

    def _adapt(self, tick_s: float) -> None:
        s = self.settings
        if tick_s > self.tick_budget_s:
            self.chunk = max(s.min_chunk_points, self.chunk // 2)
        elif tick_s < 0.5 * self.tick_budget_s:
            self.chunk = min(s.chunk_points, 2 * self.chunk)

    def _take_chunk(self, answer: list[str]) -> None:
        assert self._asked is not None
        offset, n = self._asked
        data = parse_drr(answer, len(self.tables))
        if not (data.sample_time_s > 0 and math.isfinite(data.sample_time_s)):
            raise ProtocolError(f"DRR?: SAMPLE_TIME {data.sample_time_s!r}")
        rate_hz = 1.0 / data.sample_time_s
        rows = data.values[: min(n, len(data.values))]
        if len(rows) == 0:
            raise ProtocolError(f"DRR? {offset} {n} answered no rows")
        with self.lock:
            if self.read == 0:  # the controller's own sample time, not the one we expected
                self.rate_hz = rate_hz
                self.sources = data.names
                self.points = self._points(rate_hz)
            elif not math.isclose(rate_hz, self.rate_hz, rel_tol=1e-6):
                raise ProtocolError(f"DRR? SAMPLE_TIME changed mid-record: {data.sample_time_s}")
            self._chunks.append(rows)
            self.read += len(rows)

    def _points(self, rate_hz: float) -> int:
        assert self._end_s is not None
        return max(1, math.floor((self._end_s - self.t0_s) * rate_hz) + 1)
