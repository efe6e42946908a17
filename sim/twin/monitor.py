"""The twin beside the stage: calibrate on normal operation, then watch for faults.

``TwinMonitor`` is what the stage process runs, off the tick path, on the recorder's
rows in batches (10-50 Hz): for each tick the actuator targets sent
(``target_l1_um`` … ``target_l3_um``), the strain gauges (``strain_l1_um`` …) and the
raw probe gaps (``probe1_um`` …) read after it, and ``t_s``. It starts calibrating: it
keeps the rows until they span ``calibration_s`` with ``min_rest_points`` stretches at
rest in them (normal operation: moves over the workspace, either loop mode), fits the
twin to them (``sim.twin.calibrate``) and from then on runs the tests
(``sim.twin.detect``) on every batch. Rows that are not finite (a tick without
probes: halted, disconnected) are left out, and the twin restarts after them as if the
stage rested at the next finite row. After a calibration of the stage is applied or a
reconnect, ``recalibrate`` starts over.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from sim.kinematics import StageKinematics
from sim.twin.calibrate import MIN_REST_ROWS, REST_GAUGE_UM, Calibration, calibrate, rest_points
from sim.twin.detect import Detector, DetectorConfig, Level, Thresholds, TwinAlarm
from sim.twin.fast import CompiledTwin
from sim.twin.model import PROBE_LAGS, Residuals, TwinModel, gauge_changes
from sim.types import FloatArray

TwinState = Literal["calibrating", "monitoring"]
_WARM_ROWS = 200  # well past the servo's and the probes' memories (8 and 16 rows)


@dataclass(frozen=True)
class TwinConfig:
    """The calibration window and the tests' settings."""

    calibration_s: float = 30.0
    max_calibration_s: float = 120.0  # a window still short of rest points slides on
    min_rest_points: int = 60
    servo_taps: int = 8
    map_order: int = 3
    detector: DetectorConfig = field(default_factory=DetectorConfig)

    def __post_init__(self) -> None:
        if not 0 < self.calibration_s <= self.max_calibration_s:
            raise ValueError("require 0 < calibration_s <= max_calibration_s")
        if self.min_rest_points < 0 or self.servo_taps < 1:
            raise ValueError("require min_rest_points >= 0 and servo_taps >= 1")
        if self.map_order not in (0, 1, 2, 3):
            raise ValueError(f"map_order must be 0 to 3, got {self.map_order}")


@dataclass(frozen=True)
class TwinUpdate:
    """One batch's answer: the residuals (all rows that were finite) and the new alarms."""

    residuals: Residuals
    alarms: list[TwinAlarm]
    state: TwinState


def _batch(t_s: FloatArray, *rows: FloatArray) -> tuple[FloatArray, ...]:
    """The batch as float64 arrays, t_s (N,) and three (N, 3); ValueError on a shape."""
    t = np.ascontiguousarray(t_s, dtype=np.float64).reshape(-1)
    out = [t]
    for name, a in zip(("targets_um", "gauges_um", "probes_um"), rows, strict=True):
        a = np.ascontiguousarray(a, dtype=np.float64)
        if a.shape != (t.shape[0], 3):
            raise ValueError(f"{name} must have shape ({t.shape[0]}, 3), got {a.shape}")
        out.append(a)
    return tuple(out)


class TwinMonitor:
    """See the module docstring."""

    def __init__(
        self,
        kinematics: StageKinematics,
        config: TwinConfig | None = None,
        calibration: Calibration | None = None,
        compiled: bool = True,
    ) -> None:
        """``calibration``: one found before (the same stage, the same kinematics), to
        monitor from the first batch instead of calibrating again; ``compiled``: run the
        kernel (``sim.twin.fast``) compiled when numba is there (False: as plain Python)."""
        self._compiled = compiled
        self.config = config if config is not None else TwinConfig()
        self.recalibrate(kinematics)
        if calibration is not None:
            self._use(calibration)

    def recalibrate(self, kinematics: StageKinematics | None = None) -> None:
        """Forget the calibration (and take new kinematics): calibrate again from now."""
        if kinematics is not None:
            self.kinematics = kinematics
        self.model = TwinModel(self.kinematics)
        self.calibration: Calibration | None = None
        self.detector: Detector | None = None
        self._window: list[FloatArray] = []
        self._twin = CompiledTwin(self.model, compiled=self._compiled)

    @property
    def state(self) -> TwinState:
        return "calibrating" if self.detector is None else "monitoring"

    @property
    def thresholds(self) -> Thresholds | None:
        return None if self.detector is None else self.detector.thresholds

    def levels(self) -> list[Level]:
        """Each test's statistic after the last batch, beside its threshold."""
        return [] if self.detector is None else self.detector.levels()

    def active(self) -> list[tuple[str, str]]:
        """(signal group, kind) of the alarms still above their thresholds."""
        return [] if self.detector is None else self.detector.active()

    def update(
        self, t_s: FloatArray, targets_um: FloatArray, gauges_um: FloatArray, probes_um: FloatArray
    ) -> TwinUpdate:
        """N more ticks (t_s (N,), the rest (N, 3) µm): residuals and the alarms they raise."""
        t, targets, gauges, probes = _batch(t_s, targets_um, gauges_um, probes_um)
        rows = np.concatenate([t[:, None], targets, gauges, probes], axis=1)
        if not np.isfinite(rows.sum()):  # one NaN or inf anywhere: find the rows
            rows = rows[np.isfinite(rows).all(axis=1)]
            self._twin.reset()
        space = None if self.detector is None else self.detector.space(rows.shape[0])
        res, out = self._twin.step_rows(rows, space)
        if self.detector is None:
            self._collect(rows)
            return TwinUpdate(res, [], self.state)
        return TwinUpdate(res, self.detector.process(res, out), self.state)

    def _collect(self, rows: FloatArray) -> None:
        """Keep the rows for the calibration; calibrate once the window is good enough."""
        if rows.shape[0]:
            self._window.append(rows)
        window = np.concatenate(self._window) if self._window else np.zeros((0, 10))
        span = float(window[-1, 0] - window[0, 0]) if window.shape[0] > 1 else 0.0
        cfg = self.config
        if span > cfg.max_calibration_s:  # slide: keep the newest max_calibration_s
            window = window[window[:, 0] >= window[-1, 0] - cfg.max_calibration_s]
            span = float(window[-1, 0] - window[0, 0])
        self._window = [window]
        # A loop slowed by its link or its machine records fewer rows: wait for enough.
        if span < cfg.calibration_s or window.shape[0] < MIN_REST_ROWS:
            return
        rate = (window.shape[0] - 1) / span
        history = np.repeat(window[:1, 4:7], PROBE_LAGS, 0)
        rest = gauge_changes(history, window[:, 4:7]).max(axis=1) < REST_GAUGE_UM
        if rest_points(rest, max(1, round(0.02 * rate))) < cfg.min_rest_points:
            return
        self._fit(window)

    def _fit(self, window: FloatArray) -> None:
        cols = window[:, 0], window[:, 1:4], window[:, 4:7], window[:, 7:10]
        try:
            cal = calibrate(self.kinematics, *cols, self.config.servo_taps, self.config.map_order)
        except ValueError:  # too little rest in it yet (calibrate's contract): collect on
            return
        self._use(cal)
        # the model's memory from the window's last rows, run without the tests: the
        # first of them may be mid-move, and must not count as a residual judged
        warm = CompiledTwin(self.model, compiled=self._compiled)
        warm.step_rows(window[-_WARM_ROWS:])
        self._twin.take_memory(warm)

    def _use(self, cal: Calibration) -> None:
        """Monitor with ``cal`` from now on."""
        self.calibration = cal
        self.model = cal.model(self.kinematics)
        self.detector = Detector(cal, self.model.probe_map.probe_per_actuator, self.config.detector)
        self._window = []
        self._twin = CompiledTwin(self.model, self.detector, self._compiled)
