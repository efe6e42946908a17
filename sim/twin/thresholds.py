"""What the twin's tests look for, their thresholds, and what they report.

``DetectorConfig`` holds the settings, ``Thresholds.of`` turns its false-alarm rates into
the tests' thresholds at the rows' rate (``sim.twin.stats``), ``TwinAlarm`` is one alarm
and ``Level`` a test's statistic beside its threshold. Each test's false-alarm rate
(``false_alarms_per_hour``, all its signals together) is split evenly over its
statistics and over every sample (Bonferroni): a sliding window or a CUSUM raises fewer
alarms than that bound, never more.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

from sim.twin import hypotheses as hyp
from sim.twin import stats

_SECONDS_PER_HOUR = 3600.0
N_STEP_STATS, N_DRIFT_STATS = 4, 12  # three gauges and the probes; 6 residuals x 2 sides
N_GAIN_STATS = 3 + len(hyp.GAIN_SIGNALS)
NAMING_TAIL = 1e-3  # a likelihood ratio of ~230: one signature explains the rows better


@dataclass(frozen=True)
class DetectorConfig:
    """What the tests look for and how often they may be wrong (``sim.twin.detect``)."""

    step_window_s: float = 0.05
    gain_window_s: float = 0.5
    gain_every_s: float = 0.25  # the gain tests run at most this often
    # a CUSUM's reference k, in σ of its residual: drift_allowance_min for a gauge; for a
    # probe half the offset it finds fastest, drift_allowance_um, but at least the minimum
    # (probe 1's 25 nm noise: 1σ; the 6.5 nm of probe 2's or 3's difference: 1.85σ)
    drift_allowance_um: float = 0.012
    drift_allowance_min: float = 1.0
    false_alarms_per_hour: float = 1e-3  # per test, all signals together
    max_gain: float = 0.5  # a signal following less than half its input has a step
    min_gain: float = 0.005  # smaller gain errors are the model's own, not worth an alarm
    gain_resolution: float = 0.1  # a window that cannot resolve this gain is not tested
    rearm_s: float = 1.0  # an alarm is raised again after its test was quiet this long
    naming_wait_s: float = 0.5  # longest an alarm waits for its rows to name one signal

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, int | float) and value > 0):
                raise ValueError(f"require {f.name} > 0, got {value!r}")
        if not self.false_alarms_per_hour < _SECONDS_PER_HOUR:
            raise ValueError("require false_alarms_per_hour < 3600")
        if not self.min_gain < self.max_gain:
            raise ValueError("require min_gain < max_gain")


@dataclass(frozen=True)
class Thresholds:
    """The tests' thresholds at the calibration's row rate (windows in rows)."""

    step_window: int
    step_gauge: float  # χ²_W
    step_probes: float  # χ²_3W
    drift: tuple[float, ...]  # h of each CUSUM'd residual (3 gauges, 3 probes), σ
    drift_allowance: tuple[float, ...]  # their k, σ
    gain_window: int
    gain: float  # χ²₁ (T)
    naming: float  # the T by which one signal must beat every other to be named

    @classmethod
    def of(
        cls, config: DetectorConfig, rate_hz: float, drift_sigma_um: Sequence[float]
    ) -> Thresholds:
        """The thresholds at ``rate_hz`` rows a second; ``drift_sigma_um``: the rest noise
        of each residual a CUSUM watches (3 gauges, then each probe's matched filter)."""
        if not rate_hz > 0:
            raise ValueError(f"require rate_hz > 0, got {rate_hz}")
        if len(drift_sigma_um) != 6 or not all(v > 0 for v in drift_sigma_um):
            raise ValueError("require six positive noise levels for the CUSUMs")
        k_min = config.drift_allowance_min
        ks = (k_min,) * 3 + tuple(max(config.drift_allowance_um / v, k_min)
                                  for v in drift_sigma_um[3:])  # fmt: skip
        arl = _SECONDS_PER_HOUR * rate_hz / config.false_alarms_per_hour * N_DRIFT_STATS
        per_hour = _SECONDS_PER_HOUR * rate_hz / config.false_alarms_per_hour
        w = max(1, round(config.step_window_s * rate_hz))
        alpha = 1.0 / (per_hour * N_STEP_STATS)
        gain_z = stats.normal_upper_quantile(0.5 / (per_hour * N_GAIN_STATS))
        return cls(
            step_window=w,
            step_gauge=stats.chi2_upper_quantile(w, alpha),
            step_probes=stats.chi2_upper_quantile(3 * w, alpha),
            drift=tuple(stats.cusum_threshold(k, arl) for k in ks),
            drift_allowance=ks,
            gain_window=max(2, round(config.gain_window_s * rate_hz)),
            gain=gain_z * gain_z,
            naming=stats.chi2_upper_quantile(1, NAMING_TAIL),
        )


@dataclass(frozen=True)
class TwinAlarm:
    """One alarm: the signal, the test, its statistic and threshold, the time of the
    sample that crossed, and the fault's size as the named hypothesis estimates it.

    ``value`` and ``threshold`` are the test's: a step's windowed NIS and its χ²
    quantile, a drift's CUSUM and h (σ), a gain's estimate and the smallest gain its
    window resolves. ``estimate`` is in ``unit``: "um" for an offset, "ratio" for a gain
    (−0.05: the signal follows 5 % less than it should)."""

    signal: str  # gauge_1…3, probe_1…3, pzt_1…3, stiffness
    kind: str  # step, drift, gain
    value: float
    threshold: float
    t_s: float
    estimate: float
    unit: str


@dataclass(frozen=True)
class Level:
    """A test's statistic on one signal at the end of the last batch, and its threshold."""

    signal: str
    kind: str
    value: float
    threshold: float
