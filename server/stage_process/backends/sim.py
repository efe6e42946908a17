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
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from pydantic_settings import SettingsConfigDict

from server.common.errors import NotConnectedError
from server.common.snapshot import (
    N_RV,
    RV_PROBE,
    RV_SERVO,
    RV_STRAIN,
    RV_T_S,
    RV_TRUE,
    RV_TRUE_L,
    RV_VOLTAGE,
)
from server.common.stage_info import StageInfo
from server.stage_process.backends import Readings
from server.stage_process.backends.registry import BackendOptions
from sim.plant import PlantParams, PlantReadings, SimulatedStage, kernel
from sim.plant.kernel import N_PROBE_Z, PE_N
from sim.probes import ProbeErrors, ProbeGeometry
from sim.types import Actuators, FloatArray, Pose

if TYPE_CHECKING:
    from server.common.settings import Settings

log = logging.getLogger(__name__)

# The kernel's readings vector is the loop's (``server.common.snapshot.RV_*``): exchange_packed
# hands it the loop's vector as it is, and exchange() unpacks it by these positions.
_KERNEL = (kernel.R_TRUE, kernel.R_TIP, kernel.R_GAUGE, kernel.R_VOLTS, kernel.R_SERVO)
if (*_KERNEL, kernel.R_PROBE) != (RV_TRUE, RV_TRUE_L, RV_STRAIN, RV_VOLTAGE, RV_SERVO, RV_PROBE):
    raise ImportError("sim.plant.kernel's readings layout changed: update SimStage.exchange")
if RV_T_S < kernel.R_PROBE + 3 or N_RV <= RV_T_S:
    raise ImportError("server.common.snapshot's readings layout overlaps the kernel's")

_MEMORY_EVERY_S = 0.05  # the device memory is rewritten at most this often
_SETTLE_S = 0.2  # a restored device settles this long at its targets before reporting
_Z_BATCH = 4096  # the probes' normal deviates are drawn this many at a time (1024 readings)
_PZ_N = PE_N + _Z_BATCH


NAME = "sim"
HELP = "the simulated stage of the paper (sim.plant): its noise seed is --seed"


class Options(BackendOptions):
    """The simulated stage needs nothing beyond the console's own settings."""

    model_config = SettingsConfigDict(env_prefix="MICROSTAGE_SIM_", frozen=True, extra="forbid")


def create(settings: Settings, options: Options) -> SimStage:
    """A simulated stage at the loop's rate, remembering its targets in the data directory."""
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
        # The kernel's probe vector: the probe set (``kernel.PE_N``), then the batch.
        self._pz = np.zeros(_PZ_N)
        self.probes = probes if probes is not None else ProbeGeometry()
        self.probe_errors = probe_errors if probe_errors is not None else ProbeErrors()
        self._rng = np.random.default_rng(np.random.SeedSequence([seed, 3]))
        # Drawn in batches: numpy's stream of n draws is that of n single draws, so the
        # probes read the same noise as one standard_normal(4) a reading.
        self._zi = _PZ_N  # empty: the first reading draws the first batch
        self._vector = np.zeros(N_RV)  # exchange()'s scratch readings vector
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
        self._memory_due_s = -math.inf  # the clock time of the next look at the targets
        self._memory_targets: tuple[float, ...] | None = None
        self._stopped = False  # latched by any thread (a bool's write is atomic), read per tick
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
        v = self._vector
        targets = None if targets_um is None else np.array(targets_um, dtype=np.float64)
        if targets is not None and targets.shape != (3,):
            raise ValueError(f"targets_um needs 3 values, got {targets.size}")
        self.exchange_packed(targets, dt_s, v)
        p = v.tolist()  # one conversion, then positions (``server.common.snapshot.RV_*``)
        return Readings(
            t_s=p[RV_T_S],
            strain_um=(p[9], p[10], p[11]),
            voltage_v=(p[12], p[13], p[14]),
            probe_um=(p[18], p[19], p[20]),
            servo_on=(p[15] > 0.5, p[16] > 0.5, p[17] > 0.5),
            true_pose=Pose(p[0], p[1], p[2]),
            true_l_um=(p[3], p[4], p[5]),
        )

    def exchange_packed(self, targets_um: FloatArray | None, dt_s: float, out: FloatArray) -> None:
        """``exchange`` with the targets a float64 array of 3 and the readings written into
        ``out`` (float64, the layout ``server.common.snapshot.RV_*``) instead of a Readings: the
        control loop's per-tick path. The same device, noise and memory; the plant, its
        stroke check and the probes in one compiled call."""
        if not self._connected:
            raise NotConnectedError("the simulated stage is closed")
        targets = targets_um
        if self._stop_pending:  # stop where it is: the gauges' reading becomes the target
            self._stop_pending = False
            lo, hi = self.info.stroke.min_um, self.info.stroke.max_um
            targets = np.array([min(max(float(v), lo), hi) for v in self.plant.gauge])
        elif targets is None or self._stopped:
            targets = self.plant.targets
        zi = self._zi
        if zi + N_PROBE_Z > _PZ_N:
            zi = self._draw_batch()
        self.plant.advance_probed(targets, dt_s, out, self._pz, zi)
        self._zi = zi + N_PROBE_Z
        out[RV_T_S] = self.plant.t_s
        # the memory's clock checked here: most ticks end at this line, without a call
        if self._memory_path is not None and time.monotonic() >= self._memory_due_s:
            self._remember()

    def held_targets(self) -> Actuators:
        t = self.plant.targets
        return Actuators(float(t[0]), float(t[1]), float(t[2]))

    def emergency_stop(self) -> None:
        """Latch the stop; the loop thread's next exchange holds where the gauges read."""
        if not self._stopped:
            self._stop_pending = True
            self._stopped = True

    def rearm(self) -> None:
        self._stopped = False

    # --- the servo per PZT (``ServoStage``: the loop thread, while halted) ---------------

    def servo_state(self) -> tuple[bool, bool, bool]:
        on = self.plant.servo
        return (bool(on[0] > 0.5), bool(on[1] > 0.5), bool(on[2] > 0.5))

    def set_servo(self, servo_on: Mapping[int, bool]) -> None:
        """Servo off: the PZT holds the voltage it had (voltage mode); on: bumpless."""
        if any(i not in (0, 1, 2) for i in servo_on):
            raise ValueError(f"actuators are 0, 1 and 2, got {sorted(servo_on)}")
        flags = list(self.servo_state())
        for i, on in servo_on.items():
            flags[i] = bool(on)
        self.plant.set_servo((flags[0], flags[1], flags[2]))

    # --- helpers ----------------------------------------------------------------------

    @property
    def probes(self) -> ProbeGeometry:
        """Where the probes look (the console's nominal geometry is its own copy)."""
        return self._probes

    @probes.setter
    def probes(self, geometry: ProbeGeometry) -> None:
        self._probes = geometry
        self._pz[: kernel.PG_N] = geometry.packed  # the kernel's copy, set when replaced

    @property
    def probe_errors(self) -> ProbeErrors:
        """How the simulated probes deviate from the geometry (noise, scale, offset)."""
        return self._probe_errors

    @probe_errors.setter
    def probe_errors(self, errors: ProbeErrors) -> None:
        self._probe_errors = errors
        self._pz[kernel.PG_N : PE_N] = errors.packed

    def _draw_batch(self) -> int:
        """The next batch of the probes' unit normals; returns where it starts in ``_pz``."""
        self._pz[PE_N:] = self._rng.standard_normal(_Z_BATCH)
        return PE_N

    def _draw_z(self) -> list[float]:
        """The next four unit normals of the probes' stream (one reading's)."""
        zi = self._zi
        if zi + N_PROBE_Z > _PZ_N:
            zi = self._draw_batch()
        self._zi = zi + N_PROBE_Z
        z: list[float] = self._pz[zi : zi + N_PROBE_Z].tolist()
        return z

    def _readings(self, r: PlantReadings) -> Readings:
        probe = self.probe_errors.read_z(self.probes, r.true_pose, self._draw_z())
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
        """Write the held targets (atomically) when they changed, looking at most every 50 ms."""
        if self._memory_path is None:
            return
        now = time.monotonic()
        if not (force or now >= self._memory_due_s):
            return
        self._memory_due_s = now + _MEMORY_EVERY_S  # unchanged or not: looked at again then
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
        self._memory_targets = targets
