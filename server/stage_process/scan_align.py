"""The console's readings of a wave-generator scan placed on the controller's own clock.

The generator plays the path on the controller's servo clock, which is not the console's:
the ``WGO``'s round trip leaves sample 0 uncertain by half of it, a reading's time stamp
is when its answer arrived, and an emulator that falls behind real time drops time. The
controller's record holds its strain gauges on its own clock (row i at i / rate), and
every console tick read the same gauges (``POS?``) beside the probes (``TSP?``). So each
tick is placed where the recorded gauges pass closest to what it read (near where the
tick before it was placed, refined on the segment between neighbouring rows; a tick read
while the gauges moved between its ``POS?`` and the record's rows by more than
``MATCH_UM`` is left out), and its probes' pose is compared with the path there:
e_j = probes_j − path(τ_j). The error is then interpolated at the samples' times (the
path is smooth, so the error is too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.scan import Path
from sim.types import FloatArray

FIRST_WINDOW_S = 0.5  # how far from its nominal time the first tick is looked for
WINDOW_S = 0.03  # and each next one from where the last placed one put it
MATCH_UM = 0.02  # the most a placed tick's gauges may miss the recorded ones by
_POSE = ("measured_x_um", "measured_y_um", "measured_gamma_urad")
_GAUGE = ("strain_l1_um", "strain_l2_um", "strain_l3_um")


@dataclass(frozen=True)
class Aligned:
    """Each tick's time on the controller's clock (s from the start; NaN: not placed)
    and how far it is from its nominal one (median offset, s)."""

    tau_s: FloatArray
    offset_s: float


def place(
    t_console: FloatArray, gauge_tick: FloatArray, gauge_rec: FloatArray, rate_hz: float,
    t0_s: float, duration_s: float,
) -> Aligned:  # fmt: skip
    """Controller times of the ticks (module docstring): each looked for around where the
    last one placed (the clocks drift slowly), the first within ``FIRST_WINDOW_S``; a tick
    whose gauges pass no closer than ``MATCH_UM`` to the record is not placed."""
    tau = np.full(len(t_console), math.nan)
    nominal = t_console - t0_s
    t_rec = np.arange(len(gauge_rec)) / rate_hz
    offset, window = 0.0, FIRST_WINDOW_S
    inside = (nominal >= -window) & (nominal <= duration_s + window)
    for j in np.nonzero(inside)[0]:
        centre = round((nominal[j] + offset) * rate_hz)
        w = round(window * rate_hz)
        lo, hi = max(0, centre - w), min(len(gauge_rec), centre + w + 1)
        if hi - lo < 2:
            continue
        d = np.sum((gauge_rec[lo:hi] - gauge_tick[j]) ** 2, axis=1)
        i = lo + int(np.argmin(d))
        t, miss = _refine(gauge_rec, t_rec, i, gauge_tick[j])
        if miss <= MATCH_UM:
            tau[j], offset, window = t, t - nominal[j], WINDOW_S
        else:  # lost: the clocks may have jumped apart (an emulator dropping time)
            window = min(FIRST_WINDOW_S, 2 * window)
    ok = np.isfinite(tau)
    median = float(np.median(tau[ok] - nominal[ok])) if ok.any() else math.nan
    return Aligned(tau, median)


def _refine(g: FloatArray, t: FloatArray, i: int, x: FloatArray) -> tuple[float, float]:
    """The time on the segment next to row i (before or after) that passes closest to x,
    and how close (µm)."""
    best_d, best_t = math.inf, float(t[i])
    for a, b in ((i - 1, i), (i, i + 1)):
        if a < 0 or b >= len(g):
            continue
        seg = g[b] - g[a]
        n2 = float(seg @ seg)
        u = 0.0 if n2 == 0 else min(1.0, max(0.0, float((x - g[a]) @ seg) / n2))
        d = float(np.sum((g[a] + u * seg - x) ** 2))
        if d < best_d:
            best_d, best_t = d, float(t[a] + u * (t[b] - t[a]))
    return best_t, math.sqrt(best_d)


def probes_on_path(
    columns: dict[str, FloatArray], gauge_rec: FloatArray, rate_hz: float, t0_s: float,
    path: Path, t_samples: FloatArray,
) -> tuple[FloatArray, float]:  # fmt: skip
    """The probes' pose at each sample, (n, 3): the path there plus the tick errors
    interpolated; and the ticks' median clock offset (s)."""
    placed = place(columns["t_s"], np.column_stack([columns[c] for c in _GAUGE]), gauge_rec,
                   rate_hz, t0_s, path.duration_s)  # fmt: skip
    probes = np.column_stack([columns[c] for c in _POSE])
    ok = np.isfinite(placed.tau_s) & np.all(np.isfinite(probes), axis=1)
    out = np.full((len(t_samples), 3), math.nan)
    commanded = path.evaluate(t_samples)[0]
    if ok.sum() < 2:
        return out, placed.offset_s
    tau = placed.tau_s[ok]
    order = np.argsort(tau)
    tau = tau[order]
    err = probes[ok][order] - path.evaluate(tau)[0]
    for i in range(3):
        out[:, i] = commanded[:, i] + np.interp(t_samples, tau, err[:, i], left=math.nan,
                                                right=math.nan)  # fmt: skip
    return out, placed.offset_s
