"""The emulator's servo: ``sim.plant.SimulatedStage`` advanced on the wall clock.

A thread wakes every ``chunk_s`` (1 ms) and advances the plant by the servo cycles that
have passed on the monotonic clock (10 kHz sub-steps inside the plant's compiled kernel),
so the controller's time is real time without a Python call per servo cycle. While the
data recorder runs, the chunk is cut at every ``RTR``-th cycle since the recording began,
with a sample there (the phase carries over from chunk to chunk). After a stall longer
than ``max_catch_up_s`` the missed time is dropped (counted in ``stats.dropped_s``)
rather than replayed in a burst. Everything the command side touches
is guarded by ``lock``, which the servo holds only while it advances.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from server.emulator.recorder import DataRecorder
from sim.plant import SimulatedStage

log = logging.getLogger(__name__)


@dataclass
class ServoStats:
    """What the servo thread achieved: wakes, cycles, lateness, time it had to drop."""

    wakes: int = 0
    cycles: int = 0
    max_late_s: float = 0.0
    dropped_s: float = 0.0
    busy_s: float = 0.0  # time spent advancing the plant (CPU cost of the servo)


class Servo:
    """The plant on its own real-time clock, with on-target tracking and the recorder."""

    def __init__(
        self,
        plant: SimulatedStage,
        chunk_s: float = 0.001,
        max_catch_up_s: float = 0.05,
        tolerance_um: float = 0.02,
        settle_s: float = 0.002,
    ) -> None:
        if not 0 < chunk_s <= max_catch_up_s:
            raise ValueError("require 0 < chunk_s <= max_catch_up_s")
        self.plant = plant
        self.rate_hz = plant.servo_rate_hz
        self.chunk_s = chunk_s
        self.max_cycles = int(max_catch_up_s * self.rate_hz)
        self.lock = threading.RLock()
        self.tolerance_um = tolerance_um
        self.settle_s = settle_s
        self.recorder = DataRecorder(1.0 / self.rate_hz)
        self.stats = ServoStats()
        self.targets = plant.targets.copy()
        self._in_tolerance_since = [-math.inf, -math.inf, -math.inf]  # at rest on target
        self.on_target = [True, True, True]
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ----- thread -----
    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="emulator-servo", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    def _run(self) -> None:
        # time.sleep, not Event.wait: half the CPU per wake, and stop() only waits a chunk.
        t0 = time.monotonic()
        done = 0
        next_wake = t0 + self.chunk_s
        while not self._stop.is_set():
            time.sleep(max(0.0, next_wake - time.monotonic()))
            now = time.monotonic()
            self.stats.max_late_s = max(self.stats.max_late_s, now - next_wake)
            next_wake = max(next_wake + self.chunk_s, now)  # after a stall, no burst of wakes
            due = int((now - t0) * self.rate_hz) - done
            if due > self.max_cycles:
                self.stats.dropped_s += (due - self.max_cycles) / self.rate_hz
                done += due - self.max_cycles
                due = self.max_cycles
            if due <= 0:
                continue
            with self.lock:
                self._advance(due)
            done += due
            self.stats.wakes += 1
            self.stats.busy_s += time.monotonic() - now

    # ----- the plant (caller holds the lock) -----
    def _advance(self, cycles: int) -> None:
        rec = self.recorder
        period = 1.0 / self.rate_hz
        targets = self.targets.tolist()
        left = cycles
        while left > 0:
            # A sample every RTR cycles of the recording, not at each chunk's end: the
            # phase carries over, so rows are SAMPLE_TIME apart whatever the chunk size.
            n = min(left, rec.cycles_to_sample) if rec.running else left
            self.plant.advance(targets, n * period)
            left -= n
            if rec.running:
                rec.tick(n, self.targets, self.plant.gauge, self.plant.volts)
        self.stats.cycles += cycles
        self._track_on_target()

    def _track_on_target(self) -> None:
        t = self.plant.t_s
        for i in range(3):
            if abs(self.plant.gauge[i] - self.targets[i]) > self.tolerance_um:
                self._in_tolerance_since[i] = t
                self.on_target[i] = False
            else:
                self.on_target[i] = t - self._in_tolerance_since[i] >= self.settle_s

    def set_targets(self, targets_um: np.ndarray) -> None:
        """New servo targets (µm, already checked against the travel range)."""
        self.targets = np.array(targets_um, dtype=np.float64)
        self._track_on_target()

    def hold_here(self) -> None:
        """Stop: each servoed axis takes the position it has reached as its target."""
        s = self.plant.stroke
        here = np.clip(self.plant.gauge, s.min_um, s.max_um)
        servo_on = self.plant.servo > 0.5
        self.set_targets(np.where(servo_on, here, self.targets))
