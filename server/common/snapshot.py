"""The loop's published state: a frozen snapshot replaced atomically every tick.

Handlers, the websocket fan-out and the 3D view only ever read these; they are never
mutated, so a reader holding one sees a consistent tick. The loop publishes a
``TickSnapshot``: its own copy of the tick's numbers, decoded into the fields on the
first read (a tick is 1 kHz, the stream reads 100 Hz). Here too is the layout of one
tick's readings as a vector (``RV_*``), the form the loop's per-tick path keeps them in.
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass, fields
from typing import Any, Literal

import numpy as np

from server.common.columns import COLUMNS, INDEX
from sim.types import FloatArray, Pose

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
    servo_on: Flags  # the inner servo per PZT (SVO?), as the stage last read it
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
        # array.array: the loop writes two floats a tick, which a Python float array takes
        # without numpy's scalar-assignment cost (~0.15 µs each); a window is one memcpy.
        self._late = array("d", bytes(8 * size))
        self._dur = array("d", bytes(8 * size))
        self._size = size
        self._n = 0

    def add(self, lateness_s: float, duration_s: float) -> None:
        i = self._n % self._size
        self._late[i] = lateness_s
        self._dur[i] = duration_s
        self._n += 1

    def summary(self) -> tuple[float, float, float, float, float, int]:
        """(lateness p50, p99, max, duration p50, p99) in ms, and the window length."""
        return self.window().values()

    def window(self) -> LatencyWindow:
        """A copy of the samples now, whose percentiles are computed when first read: the
        loop takes one every ``_STATS_EVERY`` ticks, and only a reader pays the sorting."""
        k = min(self._n, self._size)
        late = np.frombuffer(self._late, dtype=np.float64, count=k).copy()
        return LatencyWindow(late, np.frombuffer(self._dur, dtype=np.float64, count=k).copy())


class LatencyWindow:
    """Lateness and duration samples (s), frozen; ``values`` as ``LatencyRing.summary``."""

    __slots__ = ("_dur", "_late", "_values")

    def __init__(self, late_s: FloatArray, dur_s: FloatArray) -> None:
        self._late, self._dur = late_s, dur_s
        self._values: tuple[float, float, float, float, float, int] | None = None

    def values(self) -> tuple[float, float, float, float, float, int]:
        """(lateness p50, p99, max, duration p50, p99) in ms, and the window length."""
        if self._values is None:  # two threads may both compute it: the same numbers
            self._values = _percentiles(self._late, self._dur)
        return self._values


def _percentiles(
    late_s: FloatArray, dur_s: FloatArray
) -> tuple[float, float, float, float, float, int]:
    k = late_s.size
    if k == 0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0
    late = late_s * 1e3
    dur = dur_s * 1e3
    lp50, lp99 = np.percentile(late, (50, 99))
    dp50, dp99 = np.percentile(dur, (50, 99))
    return float(lp50), float(lp99), float(late.max()), float(dp50), float(dp99), k


# --- one tick's readings as a float64 vector: a Stage's Readings, NaN where absent ---
# true pose (x µm, y µm, γ µrad), true extensions (µm), 6:9 spare (a simulator's own
# pose reading lands there), gauges (µm), voltages (V), servo on (1.0), probe gaps (µm), t_s
RV_TRUE, RV_TRUE_L, RV_STRAIN, RV_VOLTAGE, RV_SERVO, RV_PROBE = 0, 3, 9, 12, 15, 18
RV_T_S, N_RV = 21, 22

# A published row: the recorder's columns (``server.stage_process.recorder.COLUMNS``), then the
# three
# saturated flags, which the recorder does not keep.
ROW_SATURATED = len(COLUMNS)
ROW_SERVO = ROW_SATURATED + 3
N_ROW = ROW_SERVO + 3
_FIELDS = tuple(f.name for f in fields(StateSnapshot))


class TickSnapshot(StateSnapshot):
    """A ``StateSnapshot`` whose fields are decoded from its tick's row when first read.

    ``raw`` is (row, scalars): a float64 row of ``N_ROW`` (its own copy) and the loop's
    tick, fault, connected, owner, kinematics version, whether the controller's output
    was applied (``moving``), rate, clock, overruns and ``LatencyWindow``. A field decodes
    to the same value however often, so readers in several threads agree; it is
    immutable and compares equal to the ``StateSnapshot`` with the same fields.
    """

    __slots__ = ("_raw",)

    def __getattr__(self, name: str) -> Any:
        try:
            raw = object.__getattribute__(self, "_raw")
        except AttributeError:  # a copy made by its fields (dataclasses.replace): all set
            raise AttributeError(name) from None
        if name == "stats":  # apart: its percentiles are the one costly part
            stats = _decode_stats(*raw)
            object.__setattr__(self, name, stats)
            return stats
        if name not in _FIELDS:
            raise AttributeError(name)
        # Every other field at once: each first read of a field costs a caught
        # AttributeError, and the row converts to floats once.
        for put, value in zip(_PUT, _decode(*raw).values(), strict=True):
            put(self, value)
        return object.__getattribute__(self, name)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, StateSnapshot):
            return NotImplemented
        return all(getattr(self, f) == getattr(other, f) for f in _FIELDS)

    __hash__ = StateSnapshot.__hash__

    def __repr__(self) -> str:
        return repr(StateSnapshot(**{f: getattr(self, f) for f in _FIELDS}))


_new_snapshot = object.__new__
_set_raw = TickSnapshot._raw.__set__  # type: ignore[attr-defined]


def tick_snapshot(row: FloatArray, scalars: tuple[Any, ...]) -> TickSnapshot:
    """The loop's snapshot of a tick: ``row`` must be the snapshot's own (never written again)."""
    snap: TickSnapshot = _new_snapshot(TickSnapshot)
    _set_raw(snap, (row, scalars))
    return snap


_T = INDEX["t_s"]
_SP, _MEAS, _TRUE = INDEX["setpoint_x_um"], INDEX["measured_x_um"], INDEX["true_x_um"]
_TARGET, _STRAIN = INDEX["target_l1_um"], INDEX["strain_l1_um"]
_TRUE_L, _VOLT, _PROBE = INDEX["true_l1_um"], INDEX["voltage_l1_v"], INDEX["probe1_um"]
_CLOSED, _ONT, _ONT_X = (
    INDEX["closed_loop_bool"],
    INDEX["on_target_bool"],
    INDEX["on_target_x_bool"],
)
_HALTED, _MOVE = INDEX["halted_bool"], INDEX["move_id_int"]


def _decode(row: FloatArray, scalars: tuple[Any, ...]) -> dict[str, Any]:
    """Every field of a TickSnapshot but ``stats``, from (row, scalars): one conversion of
    the row to floats, then positions (NaN in the row is an absent sensor: None)."""
    tick, fault, connected, owner, kinematics_version, active = scalars[:6]
    p = row.tolist()

    def maybe(i: int) -> Triple | None:
        return None if p[i] != p[i] else (p[i], p[i + 1], p[i + 2])

    measured, true = maybe(_MEAS), maybe(_TRUE)
    on_target = p[_ONT] > 0.5
    a, s, v = _ONT_X, ROW_SATURATED, ROW_SERVO
    return {
        "t_s": p[_T],
        "tick": tick,
        "mode": "closed" if p[_CLOSED] > 0.5 else "open",
        "setpoint": Pose(p[_SP], p[_SP + 1], p[_SP + 2]),
        "measured": None if measured is None else Pose(*measured),
        "probe_um": maybe(_PROBE),
        "true": None if true is None else Pose(*true),
        "target_um": (p[_TARGET], p[_TARGET + 1], p[_TARGET + 2]),
        "strain_um": (p[_STRAIN], p[_STRAIN + 1], p[_STRAIN + 2]),
        "voltage_v": (p[_VOLT], p[_VOLT + 1], p[_VOLT + 2]),
        "true_l_um": maybe(_TRUE_L),
        "on_target": on_target,
        "on_target_axes": (p[a] > 0.5, p[a + 1] > 0.5, p[a + 2] > 0.5),
        "saturated": (p[s] > 0.5, p[s + 1] > 0.5, p[s + 2] > 0.5),
        "servo_on": (p[v] > 0.5, p[v + 1] > 0.5, p[v + 2] > 0.5),
        "moving": active and not on_target,
        "halted": p[_HALTED] > 0.5,
        "fault": fault,
        "connected": connected,
        "move_id": int(p[_MOVE]),
        "owner": owner,
        "kinematics_version": kinematics_version,
    }


def _decode_stats(row: FloatArray, scalars: tuple[Any, ...]) -> LoopStats:
    tick, rate_hz, clock, overruns, window = scalars[0], *scalars[6:]
    return LoopStats(rate_hz, clock, tick, overruns, *window.values())


_DECODED = tuple(_decode(np.zeros(N_ROW), (0,) * 10))
if {*_DECODED, "stats"} != set(_FIELDS):
    raise ImportError("TickSnapshot decodes every field of StateSnapshot, and no other")
# The slots' own setters, in _decode's order: they bypass the frozen __setattr__.
_PUT = tuple(getattr(StateSnapshot, name).__set__ for name in _DECODED)
