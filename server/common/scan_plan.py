"""How a stage follows a scan, decided the same way by the web process (which verifies) and
the stage process (which runs it): the method, the rate the path is sampled at, and the
servo model that verification and the feed-forward use.

- ``stream``: the console's loop streams the path into the one control law, a sample per
  tick at the loop rate (the simulated stage, any stage without a wave generator). The
  servo is ``sim.scan.ServoModel`` (derived at a 1 kHz loop); at another rate its lag is
  moved to that rate's hold of the streamed sample (``at_rate``).
- ``wave``: a GCS controller's wave generator plays the path on its own servo clock, one
  table point every ``rate_cycles`` servo cycles (``WTR``, near ``WAVE_TABLE_HZ``) with
  linear interpolation in between, so no hold lags it: the servo is ``WAVE_SERVO``.

``WAVE_SERVO`` is the simulated plant's servo at the emulator's 20 kHz cycle
(``sim.scan.plant_model.servo_model(PlantParams(servo_rate_hz=20_000))`` without a hold,
a test holds them together): an assumption for a real E-727, whose tuning is its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

from server.common.stage_info import StageInfo
from sim.scan import ServoModel

Method = Literal["stream", "wave"]
WAVE_TABLE_HZ = 1000.0  # table points per second: 10 s of path is 10 001 points per table
MAX_SCAN_S = 600.0  # the longest path the console records (its arrays are preallocated)
WAVE_SERVO = ServoModel(
    loop_rate_hz=20_000.0,
    lag_s=(1.2217e-3, 1.2221e-3, 1.2280e-3),
    lag2_s2=(2.6603e-7, 2.6892e-7, 2.5713e-7),
    follow_band_hz=(1367.6, 1138.8, 1460.4),
    plain_band_hz=(218.3, 217.7, 220.1),
    first_mode_hz=1270.9,
)


@dataclass(frozen=True)
class ScanPlan:
    """How ``info``'s stage follows a scan: ``method``, the sample rate, the servo."""

    method: Method
    rate_hz: float
    rate_cycles: int  # servo cycles per sample (WTR) for a wave; 0 for a stream
    servo: ServoModel

    def to_dict(self) -> dict[str, object]:
        return {"method": self.method, "rate_hz": self.rate_hz, "rate_cycles": self.rate_cycles}


def at_rate(model: ServoModel, rate_hz: float) -> ServoModel:
    """``model``'s feed-forward moved to another stream rate: its m₁ = F₁ + Δ/2 and
    m₂ = F₂ + F₁ Δ/2 + Δ²/12 (the hold of each sample for Δ = 1/rate inverted to second
    order, ``sim.scan.plant_model``), the servo's F₁, F₂ recovered from the rate it was
    derived at. The bands are kept (capped at the new Nyquist frequency by ``band_hz``)."""
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be finite and > 0, got {rate_hz!r}")
    if rate_hz == model.loop_rate_hz:
        return model
    d0, d = 1.0 / model.loop_rate_hz, 1.0 / rate_hz
    f1 = [m - 0.5 * d0 for m in model.lag_s]
    f2 = [m2 - 0.5 * d0 * a - d0 * d0 / 12 for m2, a in zip(model.lag2_s2, f1, strict=True)]
    lag = tuple(a + 0.5 * d for a in f1)
    lag2 = tuple(b + 0.5 * d * a + d * d / 12 for a, b in zip(f1, f2, strict=True))
    return replace(model, loop_rate_hz=rate_hz, lag_s=lag, lag2_s2=lag2)  # type: ignore[arg-type]


def plan_scan(info: StageInfo, loop_rate_hz: float) -> ScanPlan:
    """The plan for a stage: a GCS controller plays the path on its wave generator, every
    other stage has the loop stream it."""
    if info.kind == "gcs" and info.servo_rate_hz > 0:
        cycles = max(1, round(info.servo_rate_hz / WAVE_TABLE_HZ))
        return ScanPlan("wave", info.servo_rate_hz / cycles, cycles, WAVE_SERVO)
    return ScanPlan("stream", loop_rate_hz, 0, at_rate(ServoModel(), loop_rate_hz))
