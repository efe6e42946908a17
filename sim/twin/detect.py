"""The twin's three tests on its residuals, with thresholds from the noise measured at
connect and the false-alarm rates asked for (``sim.twin.thresholds``). The per-row
statistics come from the compiled kernel (``sim.twin.kernel``); this module decides,
names and reports.

Residuals are normalised by the calibration's noise model first (``sim.twin.model.
NoiseModel``): each gauge residual by its standard deviation, the probe residual
whitened by its covariance (probes 2 and 3 share noise, so a fault in one of them stands
out of their difference far better than of either reading).

- **step**: the normalised innovation squared summed over a sliding window of
  ``step_window_s`` (each gauge: χ² with W degrees of freedom; the probes: 3W), against
  its χ² quantile;
- **drift**: a two-sided CUSUM (Page 1954) of each residual in units of its rest noise,
  for a probe the matched filter of an offset in it (e_jᵀΣ⁻¹r/√(e_jᵀΣ⁻¹e_j)), each
  increment weighted by how well the model knows the tick (rest variance / variance
  now); its reference k is 1σ for a gauge and, for a probe, ``drift_allowance_um``
  (12 nm: half the offset it finds fastest) in units of its noise, at least 1σ: 1σ for
  probe 1 (25 nm), 1.85σ for the 6.5 nm of probe 2's or 3's difference, so that the few
  nm the residual map misses at the workspace's corners are not a drift; decision
  interval h from the in-control run length (``sim.twin.stats.cusum_threshold``);
- **gain**: every ``gain_every_s``, over the last ``gain_window_s`` (or the rows since
  the group's last step, if fewer), the regression of each gauge residual on its
  predicted gauge and the probe residual's GLR over the gain signatures
  (``sim.twin.hypotheses``), each with a free offset (``sim.twin.gain``, from the
  kernel's running sums), against the χ²₁ quantile. A signal
  that follows less than half of its input (|θ| > ``max_gain``) is not a gain error: its
  residual is a step, and the step test reports it; one below ``min_gain`` (0.5 %) is
  within what the model itself gets wrong. A window in which the stage moved too little
  to resolve a gain of ``gain_resolution``, or that no one signature explains, is not
  judged.

The probes are one group: a step or a drift there names the signal whose signature
explains the rows after it best, waiting up to ``naming_wait_s`` for them to decide. An
alarm is raised when its statistic crosses the threshold and raised again only after
the statistic stayed quiet for ``rearm_s`` (a step's NIS within 3 sd of its mean, a
CUSUM or a gain below half its threshold; a CUSUM is carried on at most 2h, so it comes
down soon after a fault ends).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim.twin import gain, stats
from sim.twin import hypotheses as hyp
from sim.twin import kernel as kn
from sim.twin.calibrate import Calibration
from sim.twin.model import Residuals
from sim.twin.thresholds import (
    NAMING_TAIL,
    DetectorConfig,
    Level,
    Thresholds,
    TwinAlarm,
)
from sim.types import FloatArray

__all__ = ["Detector", "DetectorConfig", "Level", "Thresholds", "TwinAlarm"]

_NAMING_S = 2.0  # the rows kept to name a drift: at most this much of its CUSUM's run
_KINDS = ("step", "drift", "gain")

_GROUPS = (*hyp.GAUGES, "probes")
_REARM = 0.5  # a CUSUM's or a gain's quiet: below this fraction of its threshold


@dataclass(frozen=True)
class _Pending:
    """An alarm raised but not yet reported: named on the rows from ``rows_from`` on."""

    group: str
    kind: str
    rows_from: int  # absolute row: the naming reads the rows from here to the newest
    at: int  # absolute row of the crossing
    value: float
    threshold: float
    t_s: float


@functools.lru_cache(maxsize=64)
def _noise_limit(dof: int) -> float:
    """χ²_dof at the naming tail: what rest noise leaves unexplained, at most."""
    return stats.chi2_upper_quantile(dof, NAMING_TAIL)


class _Ring:
    """The last ``size`` rows of the kernel, appended in batches; ``rows(n)`` the newest
    n (a view). The kernel may write a batch straight into it (``space``, then
    ``append`` of that view, which then copies nothing)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._buf = np.zeros((2 * size, kn.N_OUT))
        self._end = 0

    def space(self, n: int) -> FloatArray | None:
        """A view of the next n rows to write into (None: a batch larger than the ring)."""
        if n > self.size:
            return None
        if self._end + n > self._buf.shape[0]:
            self._buf[: self.size] = self._buf[self._end - self.size : self._end].copy()
            self._end = self.size
        return self._buf[self._end : self._end + n]

    def append(self, rows: FloatArray) -> None:
        n = rows.shape[0]
        if n > self.size:
            self._buf[: self.size] = rows[-self.size :]
            self._end = self.size
            return
        view = self.space(n)
        assert view is not None
        if not np.shares_memory(view, rows):
            view[:] = rows
        self._end += n

    def rows(self, n: int) -> FloatArray:
        return self._buf[max(0, self._end - max(n, 1)) : self._end]


class Detector:
    """The three tests on the kernel's rows (``sim.twin.fast``; module docstring)."""

    def __init__(
        self, calibration: Calibration, probe_per_actuator: FloatArray, config: DetectorConfig
    ) -> None:
        self.config = config
        cov = calibration.noise.probe_cov_um2
        self.inv_cov: FloatArray = np.asarray(np.linalg.inv(cov), dtype=np.float64)
        self.whiten = np.linalg.inv(np.linalg.cholesky(cov)).T  # r @ this: unit covariance
        self.matched = self.inv_cov / np.sqrt(np.diag(self.inv_cov))[None, :]
        matched_sigma = 1.0 / np.sqrt(np.diag(self.inv_cov))  # an offset's noise, per probe
        sigmas = [*calibration.noise.gauge_sigma_um.tolist(), *matched_sigma.tolist()]
        self.thresholds = th = Thresholds.of(config, calibration.rate_hz, sigmas)
        self.step_limits = np.array([th.step_gauge] * 3 + [th.step_probes])
        self._per_actuator = np.asarray(probe_per_actuator, dtype=np.float64)
        # the statistics' thresholds: the gain test's statistic is |θ| / the θ it resolves
        self._limits = np.array([self.step_limits, [*th.drift[:3], max(th.drift[3:])], [1.0] * 4])
        # quiet, to re-arm: a step's NIS within 3 sd of its mean, a CUSUM or gain below half
        dof = np.array([th.step_window] * 3 + [3 * th.step_window], dtype=np.float64)
        quiet_step = (dof + 3.0 * np.sqrt(2.0 * dof)) / self.step_limits
        self._quiet = np.vstack([quiet_step, np.full(4, _REARM), np.full(4, _REARM)])
        naming = round(_NAMING_S * calibration.rate_hz)
        self._ring = _Ring(max(th.gain_window, 2 * th.step_window, naming) + 1)
        self._seen = 0  # rows processed
        self._stepped = np.zeros(len(_GROUPS), dtype=np.int64)  # each group's last step row
        self._pending: list[_Pending] = []  # alarms still to be named
        self._wait_rows = round(config.naming_wait_s * calibration.rate_hz)
        self._active = np.zeros((len(_KINDS), len(_GROUPS)), dtype=bool)
        self._quiet_since = np.full((len(_KINDS), len(_GROUPS)), np.nan)
        self._values = np.zeros((len(_KINDS), len(_GROUPS)))  # the statistics at the end
        self._gain_names = list(_GROUPS)
        self._gain_due_s = -np.inf

    def space(self, n: int) -> FloatArray | None:
        """Where the kernel may write the rows of the next n ticks (``process`` them)."""
        return self._ring.space(n)

    def process(self, res: Residuals, rows: FloatArray) -> list[TwinAlarm]:
        """The alarms the kernel's ``rows`` of N more ticks raise (``res`` their
        residuals), as soon as they are named: a step once ``step_window`` rows after it
        have been seen, a probe fault once its rows point at one signal, or after
        ``naming_wait_s``."""
        n = len(res)
        if n == 0:
            return []
        self._ring.append(rows)
        self._seen += n
        t_end = float(res.t_s[-1])
        self._values[:2] = rows[-1, kn.O_NIS : kn.O_NIS + 8].reshape(2, 4)
        self._limits[1] = rows[-1, kn.O_H : kn.O_H + 4]  # the leading CUSUMs' h
        if not self._active[:2].any() and rows[:, kn.O_NIS : kn.O_NIS + 8].max() <= 1.0:
            return self._report() + self._gain_if_due(t_end)  # the common case
        for g, k, r in self._crossings(0, rows[:, kn.O_NIS : kn.O_NIS + 4], t_end):
            at = self._seen - n + k
            self._stepped[g] = at
            limit = float(self.step_limits[g])
            self._pending.append(
                _Pending(_GROUPS[g], "step", at, at, r * limit, limit, float(res.t_s[k]))
            )
        for g, k, r in self._crossings(1, rows[:, kn.O_CUSUM : kn.O_CUSUM + 4], t_end):
            began = max(int(rows[k, kn.O_RUN + g]), self._seen - self._ring.size + 1)
            h = float(rows[k, kn.O_H + g])
            self._pending.append(_Pending(_GROUPS[g], "drift", began, self._seen - n + k,
                                          r * h, h, float(res.t_s[k])))  # fmt: skip
        return self._report() + self._gain_if_due(t_end)

    def _gain_if_due(self, t_s: float) -> list[TwinAlarm]:
        if t_s < self._gain_due_s:
            return []
        self._gain_due_s = t_s + self.config.gain_every_s
        return self._gain(t_s)

    def levels(self) -> list[Level]:
        """Every statistic at the end of the last batch, with its threshold."""
        out = []
        for kind, values in zip(_KINDS, self._values, strict=True):
            for g, value in enumerate(values.tolist()):
                name = self._gain_names[g] if kind == "gain" else _GROUPS[g]
                limit = float(self._limits[_KINDS.index(kind), g])
                out.append(Level(name, kind, value * limit if kind != "gain" else value, limit))
        return out

    def active(self) -> list[tuple[str, str]]:
        """(group, kind) of the alarms not yet re-armed: gauge_1…3 or probes; step, drift, gain."""
        kinds, groups = np.nonzero(self._active)
        return [
            (_GROUPS[g], _KINDS[k]) for k, g in zip(kinds.tolist(), groups.tolist(), strict=True)
        ]

    def _crossings(self, kind: int, ratio: FloatArray, t_s: float) -> list[tuple[int, int, float]]:
        """(group, first row, its ratio) of the new alarms of a test from its statistic /
        threshold (N, groups) over the batch; keeps each alarm active until it re-arms."""
        self._values[kind] = ratio[-1]
        active = self._active[kind]
        if not active.any() and ratio.max() <= 1.0:
            return []  # the common case, in two operations
        over = ratio > 1.0
        any_over: NDArray[np.bool_] = np.any(over, axis=0)
        new = []
        first = over.argmax(axis=0)
        for g in range(ratio.shape[1]):
            if not active[g] and any_over[g]:
                new.append((g, int(first[g]), float(ratio[first[g], g])))
                active[g] = True
                self._quiet_since[kind, g] = np.nan
            elif active[g] and ratio[-1, g] >= self._quiet[kind, g]:
                self._quiet_since[kind, g] = np.nan
            elif active[g]:
                if np.isnan(self._quiet_since[kind, g]):
                    self._quiet_since[kind, g] = t_s
                active[g] = t_s - self._quiet_since[kind, g] < self.config.rearm_s
        return new

    def _named(self, f: hyp.Fit, i: int, rows: int, dim: int) -> bool:
        """Whether signature i names a gain: it beats every other of its group by the
        naming margin, and what it leaves unexplained looks like the rest noise (χ² with
        dim per row less the dim + 1 fitted, at the naming tail)."""
        best = f.t_stat[i]
        rivals = f.t_stat.shape[0] > 1 and dim > 1
        if rivals and np.partition(f.t_stat, -2)[-2] > best - self.thresholds.naming:
            return False
        total = f.total[i] if f.total.shape[0] > 1 else f.total[0]
        return bool(total - best <= _noise_limit(max(1, dim * rows - dim - 1)))

    def _report(self) -> list[TwinAlarm]:
        """The pending alarms that can be named now, in the order they were raised."""
        alarms, waiting = [], []
        for p in self._pending:
            named = self._name(p)
            if named is None:
                waiting.append(p)
                continue
            name, estimate, unit = named
            alarms.append(TwinAlarm(name, p.kind, p.value, p.threshold, p.t_s, estimate, unit))
        self._pending = waiting
        return alarms

    def _name(self, p: _Pending) -> tuple[str, float, str] | None:
        """The alarm's signal, size and unit, or None to wait for more rows: a step waits
        for ``step_window`` rows after it; a probe fault until one signal explains its
        rows best by the naming margin, or for at most ``naming_wait_s``."""
        seen_after = self._seen - p.at
        if p.kind == "step" and seen_after < self.thresholds.step_window:
            return None
        rows = self._ring.rows(self._seen - p.rows_from)
        if p.group != "probes":
            c = hyp.GAUGES.index(p.group)
            wt = 1.0 / rows[:, kn.O_VG + c]
            return p.group, float(wt @ rows[:, kn.O_RG + c] / wt.sum()), "um"
        n = hyp.name_probe_fault(
            rows[:, kn.O_RP : kn.O_SC], rows[:, kn.O_DP : kn.O_LG], rows[:, kn.O_LG : kn.O_T],
            1.0 / rows[:, kn.O_SC],
            self.inv_cov, self._per_actuator, self.thresholds.naming,
        )  # fmt: skip
        if not n.decisive and seen_after < self._wait_rows:
            return None
        return n.signal, n.estimate, n.unit

    def _gain(self, t_s: float) -> list[TwinAlarm]:
        """The gain tests over the last ``gain_window`` rows, or the rows since the group's
        last step alarm if fewer (a change is judged on what came after it), from the
        kernel's running sums: a window's sums are two rows' difference."""
        th, cfg = self.thresholds, self.config
        ring = self._ring.rows(th.gain_window + 1)
        if ring.shape[0] < 2:
            return []
        n = np.clip(self._seen - self._stepped, 1, min(th.gain_window, ring.shape[0] - 1))
        sums = ring[-1, kn.O_GAIN :] - ring[-1 - n, kn.O_GAIN :]  # (4, N_GAIN)
        gauges = gain.fit_gauges(sums[:3])
        probes = gain.fit_probes(sums[3], self.inv_cov)
        best = probes.best()
        fits = [(gauges, g, 1) for g in range(3)] + [(probes, best, 3)]
        self._gain_names[3] = hyp.GAIN_SIGNALS[best]
        theta = np.append(gauges.theta, probes.theta[best])
        info = np.append(gauges.information, probes.information[best])
        smallest = np.sqrt(th.gain / info)
        self._values[2] = theta
        sized = (np.abs(theta) >= cfg.min_gain) & (np.abs(theta) <= cfg.max_gain)
        judged = (n >= 2 * th.step_window) & (smallest <= cfg.gain_resolution) & sized
        ratio = np.zeros((1, len(_GROUPS)))
        for g in np.flatnonzero(judged).tolist():  # no one signature explains it: wait
            f, i, dim = fits[g]
            if self._named(f, i, int(n[g]), dim):
                ratio[0, g] = abs(theta[g]) / smallest[g]
        return [
            TwinAlarm(self._gain_names[g], "gain", float(theta[g]), float(smallest[g]), t_s,
                      float(theta[g]), "ratio")
            for g, _k, _r in self._crossings(2, ratio, t_s)
        ]  # fmt: skip
