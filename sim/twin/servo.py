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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from sim.types import FloatArray

_RIDGE = 1e-9  # relative: keeps an unexcited tap at zero instead of at noise


@dataclass(frozen=True)
class ServoPrediction:
    """``ServoModel.predict``'s answer: gauges ĝ (N, 3) and tracking errors e (N, 3) (µm),
    the target changes behind each tick (N, 3, n: ΔT_{k−n+1} … ΔT_k) and the next history."""

    gauges_um: FloatArray
    tracking_um: FloatArray
    changes_um: FloatArray
    history_um: FloatArray


@dataclass(frozen=True)
class ServoModel:
    """c_j per actuator (rows) and tap (columns), dimensionless; see the module docstring."""

    lag: FloatArray  # (3, n)

    def __post_init__(self) -> None:
        lag = np.array(self.lag, dtype=np.float64)
        if lag.ndim != 2 or lag.shape[0] != 3 or lag.shape[1] < 1:
            raise ValueError(f"a servo model needs 3 x n taps, got shape {lag.shape}")
        if not np.all(np.isfinite(lag)):
            raise ValueError("servo model taps must be finite")
        lag.setflags(write=False)
        object.__setattr__(self, "lag", lag)
        object.__setattr__(self, "_reversed", np.ascontiguousarray(lag[:, ::-1]))

    @property
    def taps(self) -> int:
        return int(self.lag.shape[1])

    def history(self, targets_um: FloatArray) -> FloatArray:
        """The state of a servo resting at ``targets_um`` (3,): the last n targets."""
        return np.repeat(np.asarray(targets_um, dtype=np.float64).reshape(1, 3), self.taps, 0)

    def predict(self, targets_um: FloatArray, history_um: FloatArray) -> ServoPrediction:
        """Gauges ĝ and tracking errors e for the targets (N, 3) of N ticks, after the n
        targets before them (``history_um``, (n, 3))."""
        n = self.taps
        pad = np.concatenate([history_um, targets_um])
        windows = sliding_window_view(np.diff(pad, axis=0), n, axis=0)  # (N, 3, n)
        tracking = np.einsum("kij,ij->ki", windows, self._reversed)  # type: ignore[attr-defined]
        return ServoPrediction(targets_um - tracking, tracking, windows, pad[-n:])


def identify(
    targets_um: FloatArray, gauges_um: FloatArray, taps: int = 8, skip: int = 0
) -> ServoModel:
    """The c_j of each actuator by least squares: T_k − g_k = Σ_j c_j ΔT_{k−j} + noise.

    Parameters
    ----------
    targets_um, gauges_um : (N, 3) arrays
        Targets sent and gauges read at each tick, from a servo resting at the first
        targets before the first tick.
    taps : int
        How many ticks the response lasts (n).
    skip : int
        Rows left out of the fit at the start (whose servo may not have rested there).
    """
    t = np.asarray(targets_um, dtype=np.float64)
    g = np.asarray(gauges_um, dtype=np.float64)
    if t.ndim != 2 or t.shape[1] != 3 or g.shape != t.shape:
        raise ValueError("identify needs targets and gauges of the same shape (N, 3)")
    if t.shape[0] - skip < 4 * taps or skip < 0:
        raise ValueError(f"identify needs at least {4 * taps} ticks after skip for {taps} taps")
    pad = np.concatenate([np.repeat(t[:1], taps, 0), t])
    windows = sliding_window_view(np.diff(pad, axis=0), taps, axis=0)[skip:, :, ::-1]
    lag = np.zeros((3, taps))
    for i in range(3):
        x = windows[:, i, :]
        gram = x.T @ x
        ridge = _RIDGE * (np.trace(gram) + 1e-12) * np.eye(taps)
        lag[i] = np.linalg.solve(gram + ridge, x.T @ (t[skip:, i] - g[skip:, i]))
    return ServoModel(lag)


# identified from 60 s of random moves in open loop (``sim.twin.scenario``, seed 11)
PLANT_1KHZ = ServoModel(
    np.array(
        [
            [0.5015, 0.1364, 0.0404, 0.0075, 0.0035, -0.0002, 0.0009, -0.0003],
            [0.5143, 0.1508, 0.0468, 0.0109, 0.0041, 0.0005, 0.0010, -0.0002],
            [0.5021, 0.1411, 0.0401, 0.0088, 0.0036, 0.0008, 0.0000, 0.0001],
        ]
    )
)
