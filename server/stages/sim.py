"""``sim``: the simulated plant of ``sim.plant`` behind the Stage boundary.

Each exchange advances the plant (its 10 kHz inner servo and the mechanism) by ``dt_s`` of
simulated time; the loop thread paces exchanges to the wall clock, tests step them on a
virtual clock as fast as the CPU allows. The eddy-current probes are modelled as three
real ones (``sim.probes``: raw gaps with noise, scale and offset errors), read from the
true pose. The simulator also reports its truth (the true pose and PZT extensions), which
a hardware backend leaves ``None``.

A real controller keeps holding its targets when the console's process dies; the simulated
device lives inside that process, so it keeps them in a small file of the data directory
(``memory_path``) and a restarted stage process comes back where it was.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from server.stages import NotConnectedError, Readings, StageInfo
from sim.plant import PlantParams, PlantReadings, SimulatedStage, kernel
from sim.probes import ProbeErrors, ProbeGeometry
from sim.types import Actuators, Pose

if TYPE_CHECKING:
    from server.settings import Settings

log = logging.getLogger(__name__)

# advance_vector's layout, unpacked by position in exchange()
if (kernel.R_TRUE, kernel.R_TIP, kernel.R_GAUGE, kernel.R_VOLTS, kernel.R_SERVO) != (
    0,
    3,
    9,
    12,
    15,
) or kernel.N_READ != 18:
    raise ImportError("sim.plant.kernel's readings layout changed: update SimStage.exchange")

_MEMORY_EVERY_S = 0.05  # the device memory is rewritten at most this often
_SETTLE_S = 0.2  # a restored device settles this long at its targets before reporting


def create(settings: Settings) -> SimStage:
    return SimStage(
        seed=settings.seed,
        rate_hz=settings.loop_hz,
        memory_path=Path(settings.data_dir) / "sim_device.json",
    )


class SimStage:
    """The simulated stage of the paper as a Stage backend."""

    def __init__(
        self,
        params: PlantParams | None = None,
        seed: int = 0,
        rate_hz: float = 1000.0,
        probes: ProbeGeometry | None = None,
        probe_errors: ProbeErrors | None = None,
        memory_path: Path | None = None,
    ) -> None:
        self.plant = SimulatedStage(params, seed=seed)
        ratio = self.plant.servo_rate_hz / rate_hz
        if not (math.isfinite(ratio) and ratio >= 1 and abs(ratio - round(ratio)) < 1e-9):
            raise ValueError(
                f"loop rate {rate_hz:g} Hz must divide the servo rate "
                f"{self.plant.servo_rate_hz:g} Hz (e.g. 1000, 2000, 500)"
            )
        self.probes = probes if probes is not None else ProbeGeometry()
        self.probe_errors = probe_errors if probe_errors is not None else ProbeErrors()
        self._rng = np.random.default_rng(np.random.SeedSequence([seed, 3]))
        self.info = StageInfo(
            kind="sim",
            stroke=self.plant.stroke,
            servo_rate_hz=self.plant.servo_rate_hz,
            max_rate_hz=self.plant.servo_rate_hz,
            probe_channels=("probe1", "probe2", "probe3"),
            has_truth=True,
            identity="microstage simulated 3RRR stage (sim.plant)",
            description="simulated 3RRR stage: 10 kHz PZT servo, strain gauges, eddy probes",
        )
        self._memory_path = memory_path
        self._memory_written_s = -math.inf
        self._memory_targets: tuple[float, ...] | None = None
        self._stopped = threading.Event()
        self._stop_pending = False  # set by another thread; the loop thread acts on it
        self._connected = False

    # --- the Stage protocol ---------------------------------------------------------

    def connect(self) -> Readings:
        held = self._recall()
        if held is not None:
            self.plant.advance(held, _SETTLE_S)
        self._connected = True
        return self._readings(self.plant.readings())

    def close(self) -> None:
        if self._connected:
            self._remember(force=True)
        self._connected = False

    def exchange(self, targets_um: Actuators | None, dt_s: float) -> Readings:
        if not self._connected:
            raise NotConnectedError("the simulated stage is closed")
        if self._stop_pending:  # stop where it is: the gauges' reading becomes the target
            self._stop_pending = False
            lo, hi = self.info.stroke.min_um, self.info.stroke.max_um
            targets = tuple(min(max(float(v), lo), hi) for v in self.plant.gauge)
        elif self._stopped.is_set() or targets_um is None:
            targets = tuple(float(v) for v in self.plant.targets)
        else:
            targets = tuple(targets_um)
        # The plant's readings vector, not PlantReadings: one record per tick, not two.
        x, y, g, l0, l1, l2, _, _, _, s0, s1, s2, v0, v1, v2, o0, o1, o2 = (
            self.plant.advance_vector(targets, dt_s).tolist()
        )
        true_pose = Pose(x, y, g)
        readings = Readings(
            t_s=self.plant.t_s,
            strain_um=(s0, s1, s2),
            voltage_v=(v0, v1, v2),
            probe_um=self.probe_errors.read(self.probes, true_pose, self._rng),
            servo_on=(o0 > 0.5, o1 > 0.5, o2 > 0.5),
            true_pose=true_pose,
            true_l_um=(l0, l1, l2),
        )
        self._remember()
        return readings

    def held_targets(self) -> Actuators:
        t = self.plant.targets
        return Actuators(float(t[0]), float(t[1]), float(t[2]))

    def emergency_stop(self) -> None:
        """Latch the stop; the loop thread's next exchange holds where the gauges read."""
        if not self._stopped.is_set():
            self._stop_pending = True
            self._stopped.set()

    def rearm(self) -> None:
        self._stopped.clear()

    # --- helpers ----------------------------------------------------------------------

    def _readings(self, r: PlantReadings) -> Readings:
        probe = self.probe_errors.read(self.probes, r.true_pose, self._rng)
        return Readings(
            t_s=r.t_s,
            strain_um=r.strain_um,
            voltage_v=r.voltage_v,
            probe_um=probe,
            servo_on=r.servo_on,
            true_pose=r.true_pose,
            true_l_um=r.true_l_um,
        )

    def _recall(self) -> list[float] | None:
        if self._memory_path is None or not self._memory_path.is_file():
            return None
        try:
            data = json.loads(self._memory_path.read_text())
            held = [float(v) for v in data["targets_um"]]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.warning("ignoring the simulated device's memory %s: %s", self._memory_path, exc)
            return None
        s = self.info.stroke
        if len(held) != 3 or not all(s.min_um <= v <= s.max_um for v in held):
            log.warning("ignoring the simulated device's memory %s: %s", self._memory_path, held)
            return None
        return held

    def _remember(self, force: bool = False) -> None:
        """Write the held targets (atomically) when they changed, at most every 50 ms."""
        if self._memory_path is None:
            return
        now = time.monotonic()
        if not (force or now - self._memory_written_s >= _MEMORY_EVERY_S):
            return  # checked first: most ticks end here, before any rounding
        targets = tuple(round(float(v), 9) for v in self.plant.targets)
        if targets == self._memory_targets:
            return
        tmp = self._memory_path.with_suffix(".tmp")
        try:
            tmp.write_text(json.dumps({"targets_um": list(targets)}))
            os.replace(tmp, self._memory_path)
        except OSError as exc:
            log.warning("cannot write the simulated device's memory: %s", exc)
            return
        self._memory_targets, self._memory_written_s = targets, now
