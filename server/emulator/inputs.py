"""The emulated controller's input channels: strain gauges 1-3 and analog inputs 4-7.

The probes on 4-6 read the plant's true pose through ``sim.probes`` (``ProbeGeometry``
plus ``ProbeErrors`` noise); input 7 has nothing wired and reads its own noise. What a
reading goes through, in order: the probe's physics, the injected gain error and drift
(``Faults.probe_reading``), a frozen or NaN input. ``POS?`` is the input matrix applied
to these readings (the identity by default: each axis its own gauge), so a nonzero
coefficient of an analog input mixes a probe into the position, as on an E-727.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from server.emulator.faults import Faults
from server.emulator.firmware import ANALOG_CHANNELS, GAUGE_CHANNELS
from server.emulator.params import Parameters
from server.emulator.servo import Servo
from sim.probes import ProbeErrors, ProbeGeometry
from sim.types import Pose

UNWIRED_NOISE_UM = 0.001  # rms reading of an analog input with nothing connected


class Inputs:
    """Readings of every input channel the firmware has, with the faults applied."""

    def __init__(
        self,
        servo: Servo,
        faults: Faults,
        params: Parameters,
        rng: np.random.Generator,
        geometry: ProbeGeometry | None = None,
        errors: ProbeErrors | None = None,
    ) -> None:
        self.servo = servo
        self.faults = faults
        self.params = params
        self.rng = rng
        self.geometry = geometry if geometry is not None else ProbeGeometry()
        self.errors = errors if errors is not None else ProbeErrors()
        self.channels = params.firmware.channels
        self._last: dict[str, float] = {}

    def read(self, channels: list[str]) -> dict[str, float]:
        """The values of ``channels`` now (µm); one probe reading (one noise draw) for all."""
        plant = self.servo.plant
        probes: tuple[float, float, float] | None = None
        out: dict[str, float] = {}
        for ch in channels:
            if ch in GAUGE_CHANNELS:
                value = float(plant.gauge[int(ch) - 1])
            elif ch in ANALOG_CHANNELS[:3]:
                if probes is None:
                    pose = Pose(*plant.true_pose_array())
                    probes = self.errors.read(self.geometry, pose, self.rng)
                k = int(ch) - 4
                rest = self.geometry.gaps_um[k]
                value = self.faults.probe_reading(ch, probes[k], rest, self.servo.t_s)
            else:
                value = UNWIRED_NOISE_UM * float(self.rng.standard_normal())
                value = self.faults.probe_reading(ch, value, 0.0, self.servo.t_s)
            out[ch] = self._through_faults(ch, value)
        return out

    def _through_faults(self, ch: str, value: float) -> float:
        if ch in self.faults.frozen:
            value = self._last.setdefault(ch, value)
        else:
            self._last[ch] = value
        return math.nan if ch in self.faults.nan else value

    def positions(self) -> list[float]:
        """``POS?`` of each axis: its input matrix row applied to the inputs (µm)."""
        gauge: list[float] = self.servo.plant.gauge.tolist()
        if self.params.identity_matrix:
            return gauge
        rows = [self.params.matrix_row(a) for a in ("1", "2", "3")]
        used = [ch for ch in self.channels if any(row[int(ch) - 1] for row in rows)]
        values = self.read(used)
        return [sum(row[int(ch) - 1] * values[ch] for ch in used) for row in rows]

    def reader(self, channel: str) -> Callable[[], float]:
        """A callable reading ``channel`` (an analog target the servo follows)."""
        return lambda: self.read([channel])[channel]
