"""What a backend says of itself, and the device's own record of a move: data that crosses
the wire between the stage process and the web process."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from sim.types import FloatArray
from sim.workspace import StrokeRange


@dataclass(frozen=True)
class StageInfo:
    """What a backend is and offers: stroke (µm), probe inputs, rates, device identity."""

    kind: str
    stroke: StrokeRange
    servo_rate_hz: float  # the inner servo, on the device side
    max_rate_hz: float  # the fastest exchange rate it sustains: the loop runs no faster
    probe_channels: tuple[str, ...]  # names of the three eddy-current inputs; () if none
    has_truth: bool  # only a simulator knows the true pose
    identity: str = ""  # e.g. the controller's *IDN? answer
    description: str = ""
    controller_record_hz: float = 0.0  # the device's own data recorder (GCS: DRR?); 0: none
    # What the device said of itself at connect, JSON-shaped (GCS: ``server.gcs.learn``,
    # the features it degraded and why, the servo state it was found in, its limits).
    learned: dict[str, object] = field(default_factory=dict)
    # Why the console will not drive the device ("" when it will): every tick then faults
    # with this text, which names what to change on the device before a reset.
    refusal: str = ""


RecordState = Literal["pending", "armed", "reading", "complete", "failed", "cancelled"]
RECORD_BUSY: tuple[RecordState, ...] = ("pending", "armed", "reading")


@dataclass(frozen=True)
class ControllerRecord:
    """The device's own record of one move (GCS: ``DRR?``), as far as it has been read.

    Row ``k`` was sampled at ``t0_s + k / rate_hz`` on the clock of ``Readings.t_s`` (the
    console recorder's), ``t0_s`` being the moment the move's command reached the device,
    known to within ``t0_uncertainty_s`` (half the round trip that carried it)."""

    state: RecordState
    rate_hz: float  # from the device's own sample time (DRR?'s SAMPLE_TIME), nan until read
    t0_s: float
    t0_uncertainty_s: float
    names: tuple[str, ...]  # unit-suffixed columns: gauge_1_um, voltage_1_v, commanded_1_um
    sources: tuple[str, ...]  # what the device calls each column (DRR?'s NAME0, NAME1, ...)
    values: FloatArray  # (points read, len(names))
    points: int  # the record's length once known (on target plus a margin), else 0
    error: str | None = None

    @property
    def complete(self) -> bool:
        return self.state == "complete"

    def times_s(self) -> FloatArray:
        """``t_s`` of each row read, on the console recorder's clock."""
        return self.t0_s + np.arange(len(self.values)) / self.rate_hz
