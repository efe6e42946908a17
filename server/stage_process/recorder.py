"""The servo-rate data recorder: the last minute of every tick, in the stage process.

Like a PI controller's data recorder (``DRC``/``DRR?``), but for the console's own loop:
one row per tick in a fixed ring (numpy, preallocated: a tick costs one row copy), with
every column named for its unit. Moves are indexed by the tick their command was applied
and the tick they came on target, so a move's step response is a slice of the ring.
The loop thread writes without a lock; a read drops the rows overwritten while it copied.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from server.common.columns import COLUMNS, INDEX
from sim.types import FloatArray

MOVE_MARGIN_S = 0.02  # a move's trace runs this long past on target
MOVE_LONGEST_S = 2.0  # and never longer than this when it does not settle


@dataclass
class _Move:
    first_tick: int
    settled_tick: int | None = None


class Recorder:
    """A ring of ``seconds`` at ``rate_hz`` of the columns in ``COLUMNS``."""

    def __init__(self, rate_hz: float, seconds: float = 60.0) -> None:
        if not (rate_hz > 0 and seconds > 0):
            raise ValueError("require rate_hz > 0 and seconds > 0")
        self.rate_hz = rate_hz
        self.size = round(rate_hz * seconds)
        self._width = len(COLUMNS)
        self._ring: FloatArray = np.full((self.size, self._width), np.nan)
        self._n = 0  # rows written so far
        self._writing = -1  # the last tick whose row was begun (the seqlock of ``_rows``)
        self._lock = threading.Lock()
        self._moves: dict[int, _Move] = {}
        self._open_move = 0

    def add(self, row: list[float] | FloatArray, move_id: int, on_target: bool) -> None:
        """One tick's row (``COLUMNS`` order; a longer array is cut to the columns), from
        the loop thread (the only writer: it takes no lock, see ``_rows``)."""
        tick = self._writing = self._n  # begun: its slot held tick - size until now
        self._ring[tick % self.size] = row[: self._width]
        self._n = tick + 1  # counted once written
        if move_id != self._open_move:
            self._moves[move_id] = _Move(tick)
            self._open_move = move_id
            self._forget_old()
        if on_target:
            move = self._moves.get(move_id)
            if move is not None and move.settled_tick is None:
                move.settled_tick = tick

    def _forget_old(self) -> None:
        oldest = self._n - self.size
        for mid in [m for m, mv in self._moves.items() if mv.first_tick < oldest]:
            del self._moves[mid]

    def _rows(self, first: int, last: int) -> FloatArray:
        """Rows of ticks ``first..last`` (inclusive, clipped to what the ring still holds).

        The writer does not wait for readers (a tick's row costs one copy, no lock): rows
        it may have overwritten while they were copied are dropped afterwards, as a
        seqlock does. Writing tick w reuses the slot of tick w - size, so once the copy is
        done, the rows after tick ``_writing - size`` are intact."""
        with self._lock:  # readers one at a time; the writer never takes it
            n = self._n
            first = max(first, n - self.size, 0)
            last = min(last, n - 1)
            if last < first:
                return np.empty((0, len(COLUMNS)))
            idx = np.arange(first, last + 1) % self.size
            rows = self._ring[idx]  # a copy (fancy indexing)
            intact = self._writing + 1 - self.size  # read after the copy
            return rows if first >= intact else rows[intact - first :]

    @property
    def ticks(self) -> int:
        """Rows written so far: the index of the next tick's row."""
        return self._n

    def since_tick(self, tick: int, columns: list[str]) -> tuple[int, FloatArray]:
        """The rows of ticks ``tick`` onwards, of ``columns``: (the first tick returned, the
        rows). A reader that fell behind by more than the ring gets a later first tick:
        the rows between are lost (and the caller knows it)."""
        cols = np.array([INDEX[c] for c in columns], dtype=np.intp)
        with self._lock:  # readers one at a time; the writer never takes it
            n = self._n
            first = max(tick, n - self.size, 0)
            if first >= n:
                return first, np.empty((0, len(cols)))
            ticks = np.arange(first, n)
            rows = self._ring[np.ix_(ticks % self.size, cols)]  # a copy
            intact = self._writing + 1 - self.size  # read after the copy (see ``_rows``)
        if first < intact:
            return intact, rows[intact - first :]
        return first, rows

    def window(
        self,
        since_s: float | None,
        until_s: float | None,
        columns: list[str] | None = None,
        max_rows: int | None = None,
    ) -> tuple[list[str], FloatArray, int]:
        """Rows whose ``t_s`` lies in [since_s, until_s] (None: the ring's ends), of the named
        columns (all when None; each once, in the order first named), every ``k``-th row so
        that at most ``max_rows`` come back; (names, rows, k). What it copies is bounded by
        what it returns: only the time column of the ring is read whole."""
        names = list(dict.fromkeys(columns)) if columns else list(COLUMNS)
        unknown = [c for c in names if c not in INDEX]
        if unknown:
            raise ValueError(f"unknown recorder column(s): {', '.join(unknown[:5])}")
        if max_rows is not None and max_rows < 1:
            raise ValueError("require max_rows >= 1")
        cols = np.array([INDEX[c] for c in names], dtype=np.intp)
        with self._lock:  # readers one at a time; the writer never takes it
            n = self._n
            first = max(n - self.size, 0)
            ticks = np.arange(first, n)
            t = self._ring[ticks % self.size, 0]  # one column: 0.5 MB for a minute at 1 kHz
            keep = np.ones(len(t), dtype=bool)
            if since_s is not None:
                keep &= t >= since_s
            if until_s is not None:
                keep &= t <= until_s
            ticks = ticks[keep]
            every = max(1, -(-len(ticks) // max_rows)) if max_rows else 1
            ticks = ticks[::every]
            rows = self._ring[np.ix_(ticks % self.size, cols)]  # a copy of what is returned
            intact = self._writing + 1 - self.size  # read after the copy (see ``_rows``)
        return names, rows[ticks >= intact], every

    def move(self, move_id: int) -> FloatArray | None:
        """The move's rows: from the tick it was applied to on target plus the margin."""
        move = self._moves.get(move_id)
        if move is None:
            return None
        margin = round(MOVE_MARGIN_S * self.rate_hz)
        longest = round(MOVE_LONGEST_S * self.rate_hz)
        end = move.settled_tick + margin if move.settled_tick is not None else self._n
        end = min(end, move.first_tick + longest)
        return self._rows(move.first_tick, end)
