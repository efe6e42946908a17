"""The loop's published state: a frozen snapshot replaced atomically every tick.

Handlers, the websocket fan-out and the 3D view only ever read these; they are never
mutated, so a reader holding one sees a consistent tick.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from sim.types import Pose

Triple = tuple[float, float, float]
Flags = tuple[bool, bool, bool]
LoopModeName = Literal["open", "closed"]
ClockName = Literal["wall", "virtual"]


@dataclass(frozen=True, slots=True)
class LoopStats:
    """Timing of the loop thread: lateness is tick start minus its deadline."""

    rate_hz: float
    clock: ClockName
    ticks: int
    overruns: int  # deadlines missed entirely (a tick started a whole period late)
    lateness_p50_ms: float
    lateness_p99_ms: float
    lateness_max_ms: float
    tick_p50_ms: float  # duration of one step()
    tick_p99_ms: float
    window: int  # how many recent ticks the percentiles cover


@dataclass(frozen=True, slots=True)
class StateSnapshot:
    """Everything the page and the 3D view draw, for one tick of the loop."""

    t_s: float
    tick: int
    mode: LoopModeName
    setpoint: Pose
    measured: Pose | None  # from the eddy-current probes, through the kinematics object
    probe_um: Triple | None  # the three raw probe gaps
    true: Pose | None  # the simulator's truth; None for hardware
    target_um: Triple  # actuator targets sent to the inner servo
    strain_um: Triple  # strain-gauge extensions
    voltage_v: Triple
    true_l_um: Triple | None  # true PZT extensions (simulator only, for drawing)
    on_target: bool
    on_target_axes: Flags  # x, y, gamma, as PI's ONT?
    saturated: Flags
    moving: bool
    halted: bool
    fault: str | None
    connected: bool
    move_id: int  # the last move the loop has applied
    owner: str | None  # who holds the stage (a run), None when free
    stats: LoopStats
    kinematics_version: int = 0  # bumped when a calibration swaps the kinematics object


class LatencyRing:
    """The last ``size`` lateness and duration samples (s) and their percentiles (ms)."""

    def __init__(self, size: int = 2000) -> None:
        self._late = np.zeros(size)
        self._dur = np.zeros(size)
        self._n = 0

    def add(self, lateness_s: float, duration_s: float) -> None:
        i = self._n % self._late.size
        self._late[i] = lateness_s
        self._dur[i] = duration_s
        self._n += 1

    def summary(self) -> tuple[float, float, float, float, float, int]:
        """(lateness p50, p99, max, duration p50, p99) in ms, and the window length."""
        k = min(self._n, self._late.size)
        if k == 0:
            return 0.0, 0.0, 0.0, 0.0, 0.0, 0
        late = self._late[:k] * 1e3
        dur = self._dur[:k] * 1e3
        lp50, lp99 = np.percentile(late, (50, 99))
        dp50, dp99 = np.percentile(dur, (50, 99))
        return float(lp50), float(lp99), float(late.max()), float(dp50), float(dp99), k
