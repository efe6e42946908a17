"""The inner PZT servo as the twin sees it: actuator target → strain gauge, one tick at a time.

The strain-gauge servo (``sim.plant``: 10 kHz integral servo through a notch, the PZT and
the mechanism, or a PI controller's) follows each target change within a few ticks of
the console's loop. The twin models each actuator by its step response sampled at the
loop's ticks, truncated where it has settled: with ΔT_k the target change at tick k and
c_j the part of a change not yet followed j ticks later (c_j = 1 − s_j of the step
response s),

    ĝ_k = T_k − e_k,   e_k = Σ_{j<n} c_j ΔT_{k−j}          (a finite impulse response)

e_k is the tracking error the servo should still have, so it also tells the detectors how
much the model may be off while the stage moves. The c_j are identified by least squares
from recorded targets and gauges (``identify``). The simulated plant's, identified from
60 s of random moves at 1 kHz, are ``PLANT_1KHZ``: the servo follows 50 % of a change
within the tick it is made, 99 % after four ticks, and is settled to 0.1 % after six
(a test identifies them again from the plant). The console's twin identifies its own
at connect (``sim.twin.calibrate``): a PI controller's servo is not the simulator's.

**Elapsed time, not ticks.** The controller's servo runs on its own clock; the console's
ticks do not always come a period apart (a late tick 5 ms after the last at 500 Hz,
then one 0.4 ms later to regain the grid). A change read 2.5 periods after it was made
has been followed further than c_1 says. So lag j's change counts by its age in periods,
τ = (t_k − t_{k−j}) / P, the step response read between taps (linear: c(τ) between
c_⌊τ⌋ and c_⌈τ⌉, c_n = 0). Equivalently each change is split onto the two taps around
its age (``binned``), and on a regular grid that is the plain sum above.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from sim.types import FloatArray

_RIDGE = 1e-9  # relative: keeps an unexcited tap at zero instead of at noise
MEMORY_PER_TAP = 2  # rows remembered per tap: a short tick after a late one still fits


def binned(changes_um: FloatArray, age_ticks: FloatArray, taps: int) -> FloatArray:
    """Changes (N, 3, L; oldest first) of ages (N, L; in periods) split onto the taps
    0 … n−1 by linear interpolation in age (a change older than n counts on none):
    (N, 3, n), oldest tap first, so c · binned is the step response read at each age."""
    out = np.zeros((changes_um.shape[0], 3, taps))
    for m in range(taps):
        hat = np.maximum(0.0, 1.0 - np.abs(age_ticks - m))  # (N, L)
        out[:, :, taps - 1 - m] = np.einsum("kil,kl->ki", changes_um, hat)
    return out


@dataclass(frozen=True)
class ServoHistory:
    """What the servo model remembers between batches: the last L targets sent (L, 3) and
    the times of those ticks (L,), oldest first."""

    targets_um: FloatArray
    t_s: FloatArray


@dataclass(frozen=True)
class ServoPrediction:
    """``ServoModel.predict``'s answer: gauges ĝ (N, 3) and tracking errors e (N, 3) (µm),
    the target changes behind each tick on the taps by their age (N, 3, n, oldest tap
    first; ``binned``), the same of their sizes |ΔT| (for the blur), and the next history."""

    gauges_um: FloatArray
    tracking_um: FloatArray
    changes_um: FloatArray
    sizes_um: FloatArray
    history: ServoHistory


@dataclass(frozen=True)
class ServoModel:
    """c_j per actuator (rows) and tap (columns), dimensionless, at ticks ``period_s``
    apart; see the module docstring."""

    lag: FloatArray  # (3, n)
    period_s: float = 1e-3

    def __post_init__(self) -> None:
        lag = np.array(self.lag, dtype=np.float64)
        if lag.ndim != 2 or lag.shape[0] != 3 or lag.shape[1] < 1:
            raise ValueError(f"a servo model needs 3 x n taps, got shape {lag.shape}")
        if not np.all(np.isfinite(lag)):
            raise ValueError("servo model taps must be finite")
        if not (np.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"a servo model's period must be > 0 s, got {self.period_s}")
        lag.setflags(write=False)
        object.__setattr__(self, "lag", lag)
        object.__setattr__(self, "_reversed", np.ascontiguousarray(lag[:, ::-1]))

    @property
    def taps(self) -> int:
        return int(self.lag.shape[1])

    @property
    def memory(self) -> int:
        """Rows of targets the model remembers (L)."""
        return MEMORY_PER_TAP * self.taps

    def history(self, targets_um: FloatArray, t_s: float = 0.0) -> ServoHistory:
        """The state of a servo resting at ``targets_um`` (3,) at ``t_s``: the last L
        targets, on a regular grid before it."""
        n = self.memory
        ts = t_s - self.period_s * np.arange(n - 1, -1, -1, dtype=np.float64)
        return ServoHistory(
            np.repeat(np.asarray(targets_um, dtype=np.float64).reshape(1, 3), n, 0), ts
        )

    def predict(
        self, targets_um: FloatArray, history: ServoHistory, t_s: FloatArray | None = None
    ) -> ServoPrediction:
        """Gauges ĝ and tracking errors e for the targets (N, 3) of N ticks at ``t_s``
        (N,; None: a period apart after the history), after ``history``."""
        targets_um = np.asarray(targets_um, dtype=np.float64)
        if t_s is None:
            t_s = history.t_s[-1] + self.period_s * np.arange(1, targets_um.shape[0] + 1)
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        pad = np.concatenate([history.targets_um, targets_um])
        pad_t = np.concatenate([history.t_s, t])
        n = self.memory
        changes = sliding_window_view(np.diff(pad, axis=0), n, axis=0)  # (N, 3, L)
        made_at = sliding_window_view(pad_t[1:], n)  # (N, L): when each change was sent
        age = (t[:, None] - made_at) / self.period_s
        on_taps = binned(changes, age, self.taps)
        sizes = binned(np.abs(changes), age, self.taps)
        reversed_lag: FloatArray = self._reversed  # type: ignore[attr-defined]
        tracking: FloatArray = np.einsum("kij,ij->ki", on_taps, reversed_lag)
        return ServoPrediction(
            targets_um - tracking, tracking, on_taps, sizes, ServoHistory(pad[-n:], pad_t[-n:])
        )


def nominal_period_s(t_s: FloatArray) -> float:
    """The loop's period from its rows' times: the median interval (late ticks and the
    short ones after them leave it where the grid is)."""
    return float(np.median(np.diff(np.asarray(t_s, dtype=np.float64))))


def identify(
    targets_um: FloatArray,
    gauges_um: FloatArray,
    taps: int = 8,
    skip: int = 0,
    t_s: FloatArray | None = None,
) -> ServoModel:
    """The c_j of each actuator by least squares: T_k − g_k = Σ_m c_m B_km + noise, B the
    target changes on the taps by their age (``binned``; ΔT_{k−m} on a regular grid).

    Parameters
    ----------
    targets_um, gauges_um : (N, 3) arrays
        Targets sent and gauges read at each tick, from a servo resting at the first
        targets before the first tick.
    taps : int
        How many periods the response lasts (n).
    skip : int
        Rows left out of the fit at the start (whose servo may not have rested there).
    t_s : (N,) array or None
        The ticks' times; None: a regular grid at 1 kHz. The period is their median
        interval (``nominal_period_s``).
    """
    t = np.asarray(targets_um, dtype=np.float64)
    g = np.asarray(gauges_um, dtype=np.float64)
    if t.ndim != 2 or t.shape[1] != 3 or g.shape != t.shape:
        raise ValueError("identify needs targets and gauges of the same shape (N, 3)")
    if t.shape[0] - skip < 4 * taps or skip < 0:
        raise ValueError(f"identify needs at least {4 * taps} ticks after skip for {taps} taps")
    period_s = 1e-3 if t_s is None else nominal_period_s(t_s)
    probe = ServoModel(np.zeros((3, taps)), period_s)
    times = None if t_s is None else np.asarray(t_s, dtype=np.float64)
    start = 0.0 if times is None else float(times[0])
    b = probe.predict(t, probe.history(t[0], start - period_s), times).changes_um[skip:]
    lag = np.zeros((3, taps))
    for i in range(3):
        x = b[:, i, ::-1]  # newest tap first: column m is c_m's regressor
        gram = x.T @ x
        ridge = _RIDGE * (np.trace(gram) + 1e-12) * np.eye(taps)
        lag[i] = np.linalg.solve(gram + ridge, x.T @ (t[skip:, i] - g[skip:, i]))
    return ServoModel(lag, period_s)


# identified from 60 s of random moves in open loop (``sim.twin.scenario``, seed 11)
PLANT_1KHZ = ServoModel(
    np.array(
        [
            [0.5015, 0.1364, 0.0404, 0.0075, 0.0035, -0.0002, 0.0009, -0.0003],
            [0.5143, 0.1508, 0.0468, 0.0109, 0.0041, 0.0005, 0.0010, -0.0002],
            [0.5021, 0.1411, 0.0401, 0.0088, 0.0036, 0.0008, 0.0000, 0.0001],
        ]
    ),
    period_s=1e-3,
)
