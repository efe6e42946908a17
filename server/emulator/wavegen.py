"""The emulated controller's wave generator: wave tables, three generators, their commands.

As on an E-727 (manual p. 100, ``GCS.md``): ``WAV`` writes a table (``X`` a new one,
``&`` appended; the emulator knows the user-defined ``PNT`` segments only), ``WSL``
connects generator g (which drives axis g) to a table, ``WGC`` sets its cycles (0: run
until stopped), ``WTR`` its table rate in servo cycles per point and the interpolation
(0 hold, 1 linear), ``WOS`` an offset added to the output, ``WGO g 1`` starts it on the
next servo cycle and ``WGO g 0`` stops it; ``#9`` answers the running generators as a
bitmask, ``GWD?`` reads a table back (the layout of ``DRR?``), ``WMS?`` a table's
capacity, ``TWG?`` the number of generators.

While a generator runs, the servo follows its output each ``WAVE_STEP_CYCLES`` servo
cycles (the value at the step's middle; linear interpolation between table points) and
the commands that would fight it are refused with error 73 (``busy``). At the end of its
cycles a generator stops and its axis holds the last value. ``STP``, ``HLT`` and ``#24``
stop every generator. Our reading where the manual is open: a ``PNT`` segment's start
point must be 1 (each segment written in one piece), any other wave type is error 1, a
table beyond ``WMS?`` is error 17 and a started generator whose table has fewer than two
points error 17.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim.types import FloatArray

N_GENERATORS = 3  # generator g drives axis g
N_TABLES = 8
TABLE_POINTS = 65_536  # WMS?: an assumption, the E-727's figure is not published
WAVE_STEP_CYCLES = 4  # the servo follows the output in steps of this many cycles
BUSY = 73


class WaveError(Exception):
    """A wave command refused with a GCS code."""

    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise WaveError(1) from None


def _float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise WaveError(1) from None
    if not math.isfinite(v):
        raise WaveError(1)
    return v


@dataclass
class Generator:
    """One generator's settings and, while it runs, the cycle it started at."""

    table: int = 0  # WSL: 0 for none
    cycles: int = 1  # WGC: 0 runs until stopped
    rate: int = 1  # WTR: servo cycles per table point
    interpolation: int = 1  # WTR: 0 hold each point, 1 linear
    offset: float = 0.0  # WOS
    start_cycle: int | None = None  # running since this servo cycle
    points: FloatArray = field(default_factory=lambda: np.zeros(0))  # the table, at start


class WaveGenerators:
    """Tables and generators; the device's lock guards every call."""

    def __init__(self, table_points: int = TABLE_POINTS) -> None:
        self.table_points = table_points
        self.tables: list[list[float]] = [[] for _ in range(N_TABLES)]
        self.generators = [Generator() for _ in range(N_GENERATORS)]

    # ----- state -----
    @property
    def mask(self) -> int:
        """``#9``: bit g-1 set while generator g runs."""
        return sum(1 << i for i, g in enumerate(self.generators) if g.start_cycle is not None)

    def driving(self, axis: int) -> bool:
        """Whether a generator drives axis ``axis`` (0-2) now."""
        return self.generators[axis].start_cycle is not None

    def stop_all(self) -> None:
        for g in self.generators:
            g.start_cycle = None

    def output(self, axis: int, cycle: float) -> tuple[float, bool]:
        """Generator ``axis``'s output at servo cycle ``cycle`` (µm), and whether it has run
        its cycles (it then holds its last value)."""
        g = self.generators[axis]
        assert g.start_cycle is not None
        n = len(g.points)
        u = max(0.0, (cycle - g.start_cycle) / g.rate)
        end = g.cycles * n - 1 if g.cycles else math.inf
        if u >= end:
            return g.offset + float(g.points[-1]), True
        k = int(u)
        frac = u - k if g.interpolation else 0.0
        a, b = g.points[k % n], g.points[(k + 1) % n]
        return g.offset + float(a + frac * (b - a)), False

    # ----- commands -----
    def _table(self, text: str) -> int:
        t = _int(text)
        if not 1 <= t <= N_TABLES:
            raise WaveError(17)
        return t

    def _generator(self, text: str) -> int:
        g = _int(text)
        if not 1 <= g <= N_GENERATORS:
            raise WaveError(17)
        return g

    def _idle(self, g: int) -> Generator:
        gen = self.generators[g - 1]
        if gen.start_cycle is not None:
            raise WaveError(BUSY)
        return gen

    def wav(self, args: list[str]) -> None:
        """``WAV table X|& PNT 1 n v1 … vn``."""
        if len(args) < 6:
            raise WaveError(26)
        table, append, kind = self._table(args[0]), args[1], args[2].upper()
        if append not in ("X", "&") or kind != "PNT":
            raise WaveError(1)
        start, n = _int(args[3]), _int(args[4])
        values = [_float(v) for v in args[5:]]
        if start != 1 or n < 1:
            raise WaveError(17)
        if n != len(values):
            raise WaveError(24)
        if any(g.start_cycle is not None and g.table == table for g in self.generators):
            raise WaveError(BUSY)
        points = [] if append == "X" else self.tables[table - 1]
        if len(points) + n > self.table_points:
            raise WaveError(17)
        self.tables[table - 1] = points + values

    def wsl(self, args: list[str]) -> None:
        for g, t in self._pairs(args):
            table = _int(t)
            if not 0 <= table <= N_TABLES:
                raise WaveError(17)
            self._idle(self._generator(g)).table = table

    def wgc(self, args: list[str]) -> None:
        for g, c in self._pairs(args):
            cycles = _int(c)
            if cycles < 0:
                raise WaveError(17)
            self._idle(self._generator(g)).cycles = cycles

    def wos(self, args: list[str]) -> None:
        for g, v in self._pairs(args):
            self._idle(self._generator(g)).offset = _float(v)

    def wtr(self, args: list[str]) -> None:
        """``WTR gen rate interpolation``; generator 0 sets them all."""
        if len(args) != 3:
            raise WaveError(26 if len(args) < 3 else 24)
        g, rate, interp = _int(args[0]), _int(args[1]), _int(args[2])
        if not 0 <= g <= N_GENERATORS or not 1 <= rate <= 65_535 or interp not in (0, 1):
            raise WaveError(17)
        for i in range(N_GENERATORS) if g == 0 else (g - 1,):
            gen = self._idle(i + 1)
            gen.rate, gen.interpolation = rate, interp

    def wgo(self, args: list[str], cycle: int) -> list[int]:
        """``WGO gen mode …``: 0 stops, 1 (or 257, "start at the end position") starts on
        the next servo cycle; the axes started, all checked before any starts."""
        pairs = [(self._generator(g), _int(m)) for g, m in self._pairs(args)]
        if any(m not in (0, 1, 257) for _, m in pairs):
            raise WaveError(17)
        for g, m in pairs:
            gen = self.generators[g - 1]
            if (
                m
                and gen.start_cycle is None
                and (not gen.table or len(self.tables[gen.table - 1]) < 2)
            ):
                raise WaveError(17)
        started = []
        for g, m in pairs:
            gen = self.generators[g - 1]
            if not m:
                gen.start_cycle = None
            elif gen.start_cycle is None:
                gen.points = np.array(self.tables[gen.table - 1])
                gen.start_cycle = cycle
                started.append(g - 1)
        return started

    @staticmethod
    def _pairs(args: list[str]) -> list[tuple[str, str]]:
        if not args:
            raise WaveError(26)
        if len(args) % 2:
            raise WaveError(24)
        return list(zip(args[::2], args[1::2], strict=True))

    # ----- queries -----
    def gwd(self, args: list[str], digits: int) -> list[str]:
        """``GWD? start n table …``: the layout of ``DRR?`` (a header, then rows)."""
        if len(args) < 3:
            raise WaveError(26)
        start, n = _int(args[0]), _int(args[1])
        tables = [self._table(t) for t in args[2:]]
        if start < 1 or n < 1:
            raise WaveError(17)
        cols = [self.tables[t - 1][start - 1 : start - 1 + n] for t in tables]
        rows = min(len(c) for c in cols)
        if rows == 0:
            raise WaveError(77)
        header = ["# TYPE = 1", "# SEPARATOR = 32", f"# DIM = {len(tables)}",
                  f"# NDATA = {rows}",
                  *(f"# NAME{k} = Wave table {t}" for k, t in enumerate(tables)),
                  "# END_HEADER"]  # fmt: skip
        fmt = " ".join([f"%.{digits - 1}e"] * len(tables))
        return header + [fmt % tuple(c[i] for c in cols) for i in range(rows)]

    def per_generator(self, args: list[str], value: str) -> list[str]:
        gens = [self._generator(g) for g in args] or list(range(1, N_GENERATORS + 1))
        out = []
        for g in gens:
            gen = self.generators[g - 1]
            text = {
                "WSL?": str(gen.table),
                "WGC?": str(gen.cycles),
                "WOS?": f"{gen.offset:.9e}",
                "WTR?": f"{gen.rate} {gen.interpolation}",
                "WGO?": str(int(gen.start_cycle is not None)),
            }[value]
            out.append(f"{g}={text}")
        return out

    def wms(self, args: list[str]) -> list[str]:
        tables = [self._table(t) for t in args] or list(range(1, N_TABLES + 1))
        return [f"{t}={self.table_points}" for t in tables]
