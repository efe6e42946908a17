"""The emulator's servo: ``sim.plant.SimulatedStage`` advanced on the wall clock.

A thread wakes every ``chunk_s`` (1 ms) and advances the plant by the servo cycles that
have passed on the monotonic clock (the servo's sub-steps inside the plant's compiled
kernel), so the controller's time is real time without a Python call per servo cycle.
A client's commands first bring it to the instant they arrive (``sync``): a reading is
of the plant then, not of the last chunk (up to a late wake behind).
While the data recorder runs, the chunk is cut at every ``RTR``-th cycle since the
recording began, with a sample there (the phase carries over from chunk to chunk). After
a stall longer than ``max_catch_up_s`` the missed time is dropped (``stats.dropped_s``)
rather than replayed in a burst. Everything the command side touches is guarded by
``lock``, which the servo holds only while it advances.

As an E-727 does, the servo follows the commanded target through a slew-rate limiter
(0x07000200, switched by ``VCO``): the target it holds moves toward ``MOV``'s by at most
``slew_um_per_s``, cut in steps of ``SLEW_STEP_CYCLES`` cycles. An axis whose target an
analog input commands follows that input. Two faults act here: a PZT that lost stroke
(``stroke_factor``: it needs ``1/factor`` of the voltage, seen in ``VOL?``) and a hinge
stiffness change (``set_stiffness``, a plant rebuilt with the same state).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from server.emulator.recorder import DataRecorder
from server.emulator.wavegen import WAVE_STEP_CYCLES, WaveGenerators
from sim.plant import SimulatedStage
from sim.types import FloatArray

log = logging.getLogger(__name__)
SLEW_STEP_CYCLES = 10  # the limiter's ramp in steps of this many cycles (0.5 ms at 20 kHz)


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
        slew_um_per_s: float = math.inf,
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
        self.slew_um_per_s = np.full(3, slew_um_per_s)  # per axis (0x07000200, in µm/s)
        self.slew_on = [True, True, True]  # VCO
        self.recorder = DataRecorder(1.0 / self.rate_hz)
        self.waves = WaveGenerators()
        self.stats = ServoStats()
        self.t_s = 0.0  # the controller's clock: servo cycles done / rate
        self.targets = plant.targets.copy()  # as commanded (MOV?)
        self.held = plant.targets.copy()  # as the servo follows them (after the limiter)
        self.stroke_factor = np.ones(3)  # extension per volt kept by each PZT
        self.stiffness = 1.0
        self.analog_targets: dict[int, Callable[[], float]] = {}  # axis -> input reading
        self._base_params = plant.params
        self._in_tolerance_since = [-math.inf, -math.inf, -math.inf]  # at rest on target
        self.on_target = [True, True, True]
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._clock_t0: float | None = None  # monotonic time of cycle 0 (``catch_up``)
        self._cycles_done = 0

    # ----- thread -----
    def start(self) -> None:
        self._stop.clear()
        with self.lock:  # the clock starts now: no time before it to replay
            self._clock_t0, self._cycles_done = time.monotonic(), 0
        self._thread = threading.Thread(target=self._run, name="emulator-servo", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    def _run(self) -> None:
        # time.sleep, not Event.wait: half the CPU per wake, and stop() only waits a chunk.
        next_wake = time.monotonic() + self.chunk_s
        while not self._stop.is_set():
            time.sleep(max(0.0, next_wake - time.monotonic()))
            now = time.monotonic()
            self.stats.max_late_s = max(self.stats.max_late_s, now - next_wake)
            next_wake = max(next_wake + self.chunk_s, now)  # after a stall, no burst of wakes
            with self.lock:
                if self.catch_up(now) > 0:
                    self.stats.wakes += 1

    def sync(self) -> None:
        """Bring a running servo to this instant (caller holds the lock); a servo stepped
        by hand (``_advance``, in tests) stays where it is."""
        if self._thread is not None:
            self.catch_up()

    def catch_up(self, now: float | None = None) -> int:
        """Advance the plant by the servo cycles passed on the monotonic clock until ``now``
        (caller holds the lock); the cycles run. The thread calls it every chunk, and a
        client's commands before they run, so what they read is the plant at that instant
        and not up to a chunk (or a late wake) behind it, as a controller whose servo runs
        at its own rate answers."""
        now = time.monotonic() if now is None else now
        if self._clock_t0 is None:
            self._clock_t0 = now
        due = int((now - self._clock_t0) * self.rate_hz) - self._cycles_done
        if due > self.max_cycles:
            self.stats.dropped_s += (due - self.max_cycles) / self.rate_hz
            self._cycles_done += due - self.max_cycles
            due = self.max_cycles
        if due <= 0:
            return 0
        start = time.monotonic()
        self._advance(due)
        self._cycles_done += due
        self.stats.busy_s += time.monotonic() - start  # by the thread or by a command's sync
        return due

    # ----- the plant (caller holds the lock) -----
    def _advance(self, cycles: int) -> None:
        rec = self.recorder
        period = 1.0 / self.rate_hz
        self._follow_analog()
        left = cycles
        held = self.held.tolist()
        volts = self.plant.volts if self.full_stroke else None
        while left > 0:
            # A sample every RTR cycles of the recording, not at each chunk's end: the
            # phase carries over, so rows are SAMPLE_TIME apart whatever the chunk size.
            n = min(left, rec.cycles_to_sample) if rec.running else left
            if self.waves.mask:  # the generator's output at the step's middle
                n = min(n, WAVE_STEP_CYCLES)
                self._follow_waves(self.stats.cycles + cycles - left + 0.5 * n)
                held = self.held.tolist()
            elif held != self.targets.tolist():  # the limiter is ramping
                n = min(n, SLEW_STEP_CYCLES)
                self._slew(n * period)
                held = self.held.tolist()
            self.plant.advance_vector(held, n * period)
            left -= n
            if rec.running:
                rec.tick(
                    n, self.targets, self.plant.gauge, self.volts_v if volts is None else volts
                )
        self.stats.cycles += cycles
        self.t_s += cycles * period
        self._track_on_target()

    def follow_waves(self) -> None:
        """The running generators' outputs now (a generator just started: its point 0)."""
        self._follow_waves(float(self.stats.cycles))
        self._track_on_target()

    def _follow_waves(self, cycle: float) -> None:
        """Each axis a generator drives takes its output at ``cycle`` as its target; one
        that has run its cycles stops there, its axis holding the last value."""
        s = self.plant.stroke
        for i in range(3):
            if self.waves.driving(i):
                value, ended = self.waves.output(i, cycle)
                self.targets[i] = self.held[i] = min(max(value, s.min_um), s.max_um)
                if ended:
                    self.waves.generators[i].start_cycle = None

    def _slew(self, dt_s: float) -> None:
        """The limiter: the held target moves toward the commanded one by slew x dt."""
        for i in range(3):
            step = float(self.slew_um_per_s[i]) * dt_s
            gap = self.targets[i] - self.held[i]
            limited = self.slew_on[i] and abs(gap) > step
            self.held[i] = self.held[i] + math.copysign(step, gap) if limited else self.targets[i]

    def _follow_analog(self) -> None:
        s = self.plant.stroke
        for i, read in self.analog_targets.items():
            value = read()
            if math.isfinite(value):
                self.targets[i] = min(max(value, s.min_um), s.max_um)

    @property
    def full_stroke(self) -> bool:
        """No PZT has lost stroke: the amplifier outputs are the plant's own voltages."""
        return bool(np.all(self.stroke_factor == 1.0))

    @property
    def volts_v(self) -> FloatArray:
        """The amplifier outputs: a PZT that lost stroke needs 1/factor of the voltage."""
        return self.plant.volts / self.stroke_factor

    def _track_on_target(self) -> None:
        t = self.t_s
        for i in range(3):
            if abs(self.plant.gauge[i] - self.targets[i]) > self.tolerance_um:
                self._in_tolerance_since[i] = t
                self.on_target[i] = False
            else:
                self.on_target[i] = t - self._in_tolerance_since[i] >= self.settle_s

    def set_targets(self, targets_um: FloatArray, limited: bool = True) -> None:
        """New servo targets (µm, already checked against the travel range); through the
        slew-rate limiter unless ``limited`` is false (a stop, a closing loop)."""
        self.targets = np.array(targets_um, dtype=np.float64)
        if not limited:
            self.held = self.targets.copy()
        self._track_on_target()

    def hold_here(self, axes: tuple[int, ...] = (0, 1, 2)) -> None:
        """Stop: each servoed axis given takes the position it has reached as its target."""
        s = self.plant.stroke
        here = np.clip(self.plant.gauge, s.min_um, s.max_um)
        stop = np.zeros(3, dtype=bool)
        stop[list(axes)] = True
        stop &= self.plant.servo > 0.5
        self.held = np.where(stop, here, self.held)
        self.targets = np.where(stop, here, self.targets)
        self._track_on_target()

    def set_stiffness(self, factor: float) -> None:
        """Every hinge ``factor`` times as stiff: the plant rebuilt, its state carried over."""
        if factor == self.stiffness:
            return
        p = self._base_params
        params = dataclasses.replace(p, stiffness_n_per_m=p.stiffness_n_per_m * factor)
        new = SimulatedStage(params, seed=int(self.stats.cycles) % 2**31)
        old = self.plant
        for name in (
            "x",
            "volts",
            "integ",
            "notch",
            "gauge",
            "servo",
            "voltage_set",
            "targets",
            "play",
        ):
            getattr(new, name)[...] = getattr(old, name)
        self.plant, self.stiffness = new, factor
        log.info("fault injection: hinge stiffness x%g", factor)
