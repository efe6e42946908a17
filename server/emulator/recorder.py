"""The emulator's data recorder: tables of one signal each, sampled every ``RTR`` cycles.

Options (``DRC``): 1 commanded position, 2 actual (gauge) position, 3 position error,
7 piezo voltage, each of an axis ``1``-``3``. Triggers (``DRT``): 0 off (our power-on
state, so an idle emulator spends no time recording), 1 on the next position-changing
command, 2 on the next command, 4 at once; 1 and 2 fire once and then disarm. A start
clears every table; recording stops when the tables are full. ``DRL?`` answers how many
points are recorded so far (an E-727 command the console relies on to never ask ``DRR?``
for points not yet recorded).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.types import FloatArray

TOTAL_POINTS = 262_144  # the E-727's recorder memory, shared by its tables
N_TABLES = 8
CAPACITY = TOTAL_POINTS // N_TABLES
OPTIONS = {1: "Commanded Position", 2: "Actual Position", 3: "Position Error", 7: "Voltage"}
TRIGGERS = (0, 1, 2, 4)
AXES = ("1", "2", "3")


class RecorderError(Exception):
    """A recorder command refused with a GCS code (57 table, 58 source, 59 option, 17, 77)."""

    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


@dataclass
class TableConfig:
    source: str
    option: int


class DataRecorder:
    """Recorder state; the servo thread calls ``sample`` every ``rate_cycles`` cycles."""

    def __init__(self, servo_cycle_s: float) -> None:
        self.servo_cycle_s = servo_cycle_s
        self.tables = [TableConfig(AXES[i % 3], 2) for i in range(N_TABLES)]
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
        if source not in AXES:
            raise RecorderError(58)
        if option not in OPTIONS:
            raise RecorderError(59)
        self.tables[table - 1] = TableConfig(source, option)

    def set_trigger(self, table: int, trigger: int) -> None:
        """``DRT``: table 0 means all; the trigger is common to every table here."""
        if not 0 <= table <= N_TABLES:
            raise RecorderError(57)
        if trigger not in TRIGGERS:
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
        if self.trigger == 2 or (self.trigger == 1 and moves):
            self.trigger = 0
            self.start()

    def sample(self, targets_um: FloatArray, gauge_um: FloatArray, volts_v: FloatArray) -> None:
        """One recorder row from the servo state (µm, µm, V)."""
        row = self._data[self.count]
        for j, cfg in enumerate(self.tables):
            i = int(cfg.source) - 1
            if cfg.option == 1:
                row[j] = targets_um[i]
            elif cfg.option == 2:
                row[j] = gauge_um[i]
            elif cfg.option == 3:
                row[j] = targets_um[i] - gauge_um[i]
            else:
                row[j] = volts_v[i]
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
            f"# SAMPLE_TIME = {self.rate_cycles * self.servo_cycle_s:.6e}",
            f"# NDATA = {rows.shape[0]}",
        ]
        for k, t in enumerate(tables):
            cfg = self.tables[t - 1]
            header.append(f"# NAME{k} = {OPTIONS[cfg.option]} of axis {cfg.source}")
        header.append("# END_HEADER")
        row = " ".join(["%.6e"] * len(tables))  # one format per row: this runs under the lock
        return header + [row % tuple(r) for r in rows.tolist()]
