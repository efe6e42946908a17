"""The emulator's data recorder: tables of one signal each, sampled every ``RTR`` cycles.

Options (``DRC``): 1 commanded position, 2 actual (gauge) position, 3 position error of an
axis ``1``-``3``, 7 the control voltage of an output channel (``1``-``3``; the identity
output matrix makes it the axis's). Triggers (``DRT``), as the E-727's: 0 default (the
wave generator's ``WGO`` starts recording, ``server.emulator.wave_commands``; the power-on state),
1 every position-changing command, which restarts the record at each ``MOV``, 2 the next
command then disarms, 3 the external input (never fires here), 4 at once, 6 the next
position-changing command then disarms. The firmware's ``triggers`` say which are there.
A start clears every table; recording stops when the tables are full. ``DRL?`` answers
how many points are recorded so far.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim.types import FloatArray

TOTAL_POINTS = 262_144  # the E-727's recorder memory, shared by its tables
N_TABLES = 8
CAPACITY = TOTAL_POINTS // N_TABLES
OPTIONS = {1: "Commanded Position", 2: "Actual Position", 3: "Position Error", 7: "Voltage"}
TRIGGERS = (0, 1, 2, 3, 4, 6)
AXES = ("1", "2", "3")
ONE_SHOT = {2: False, 6: True}  # disarming triggers, and whether only a move fires them


class RecorderError(Exception):
    """A recorder command refused with a GCS code (57 table, 58 option, 59 source, 17, 77)."""

    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


@dataclass
class TableConfig:
    source: str
    option: int


class DataRecorder:
    """Recorder state; the servo thread calls ``sample`` every ``rate_cycles`` cycles."""

    def __init__(
        self,
        servo_cycle_s: float,
        triggers: tuple[int, ...] = TRIGGERS,
        options: tuple[int, ...] = tuple(OPTIONS),
    ) -> None:
        self.servo_cycle_s = servo_cycle_s
        self.digits = 10  # significant digits in DRR? answers
        self.triggers = triggers
        self.options = options
        self.tables = [TableConfig(AXES[i % 3], 2) for i in range(N_TABLES)]
        self._picks = self._gather()
        self.trigger = 0
        self.rate_cycles = 1
        self.running = False
        self.count = 0
        self._cycles_left = 1
        self._data = np.zeros((0, N_TABLES))

    # ----- configuration (GCS commands) -----
    def configure(self, table: int, source: str, option: int) -> None:
        if not 1 <= table <= N_TABLES:
            raise RecorderError(57)
        if option not in OPTIONS or option not in self.options:
            raise RecorderError(58)
        if source not in AXES:
            raise RecorderError(59)
        self.tables[table - 1] = TableConfig(source, option)
        self._picks = self._gather()

    def _gather(self) -> NDArray[np.intp]:
        """Where each table's value sits in ``sample``'s signal vector."""
        slot = {1: 0, 2: 1, 3: 2, 7: 3}
        return np.array([3 * slot[c.option] + int(c.source) - 1 for c in self.tables], np.intp)

    def set_trigger(self, table: int, trigger: int) -> None:
        """``DRT``: table 0 means all; the trigger is common to every table here."""
        if not 0 <= table <= N_TABLES:
            raise RecorderError(57)
        if trigger not in TRIGGERS or trigger not in self.triggers:
            raise RecorderError(17)
        self.trigger = trigger
        if trigger == 4:
            self.start()

    def set_rate(self, cycles: int) -> None:
        if not 1 <= cycles <= 1_000_000:
            raise RecorderError(17)
        self.rate_cycles = cycles

    # ----- events -----
    def start(self) -> None:
        self._data = np.zeros((CAPACITY, N_TABLES))
        self.count = 0
        self.running = True
        self._cycles_left = self.rate_cycles

    @property
    def cycles_to_sample(self) -> int:
        """Servo cycles until the next row is due (RTR cycles after the previous one)."""
        return self._cycles_left

    def tick(
        self, cycles: int, targets_um: FloatArray, gauge_um: FloatArray, volts_v: FloatArray
    ) -> None:
        """``cycles`` servo cycles have passed (at most ``cycles_to_sample``): a row when due."""
        self._cycles_left -= cycles
        if self._cycles_left <= 0:
            self._cycles_left = self.rate_cycles
            self.sample(targets_um, gauge_um, volts_v)

    def on_command(self, moves: bool) -> None:
        """A command was executed; ``moves`` when it changed a target."""
        if self.trigger == 1 and moves:
            self.start()  # restarts: every MOV begins the record again
        elif self.trigger in ONE_SHOT and (moves or not ONE_SHOT[self.trigger]):
            self.trigger = 0
            self.start()

    def sample(self, targets_um: FloatArray, gauge_um: FloatArray, volts_v: FloatArray) -> None:
        """One recorder row from the servo state (µm, µm, V): each table's signal picked
        from (commanded, gauge, error, voltage) of every axis in one gather."""
        signals = np.concatenate((targets_um, gauge_um, targets_um - gauge_um, volts_v))
        self._data[self.count] = signals[self._picks]
        self.count += 1
        if self.count >= CAPACITY:
            self.running = False

    # ----- reading (DRL?, DRR?) -----
    def recorded(self, tables: list[int]) -> list[str]:
        """The ``DRL?`` answer: points recorded so far, per table (all tables share it)."""
        if any(not 1 <= t <= N_TABLES for t in tables):
            raise RecorderError(57)
        return [f"{t}={self.count}" for t in (tables or range(1, N_TABLES + 1))]

    def read(self, offset: int, n: int, tables: list[int]) -> list[str]:
        """The ``DRR?`` answer lines: header, then rows (offset from 1)."""
        if offset < 1 or n < 1:
            raise RecorderError(17)
        if any(not 1 <= t <= N_TABLES for t in tables):
            raise RecorderError(57)
        rows = self._data[offset - 1 : min(offset - 1 + n, self.count)][:, [t - 1 for t in tables]]
        if rows.shape[0] == 0:
            raise RecorderError(77)
        header = [
            "# REM microstage E-727 emulator",
            "# VERSION = 1",
            "# TYPE = 1",
            "# SEPARATOR = 32",
            f"# DIM = {len(tables)}",
            f"# SAMPLE_TIME = {self.rate_cycles * self.servo_cycle_s:.{self.digits - 1}e}",
            f"# NDATA = {rows.shape[0]}",
        ]
        for k, t in enumerate(tables):
            cfg = self.tables[t - 1]
            header.append(f"# NAME{k} = {OPTIONS[cfg.option]} of axis {cfg.source}")
        header.append("# END_HEADER")
        row = " ".join([f"%.{self.digits - 1}e"] * len(tables))  # one format: under the lock
        return header + [row % tuple(r) for r in rows.tolist()]
