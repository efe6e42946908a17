"""What the digital twin beside the stage says, as both processes see it: the ``twin``
operation's result (``server.wire.ops.TWIN``) and the summary the stream carries for
``/api/health``. Plain data, every number unit-suffixed; a value not yet known is None
(JSON has no NaN)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

TwinStateName = Literal["off", "calibrating", "monitoring"]
RECENT_ALARMS = 50  # the alarms the op returns, newest last: a page needs only the last few
HISTORY_HZ = 100.0  # the pose residual's history is kept at this rate (a plot, not the data)
HISTORY_S = 30.0  # and this long


def finite(v: float) -> float | None:
    """A number for JSON: None for NaN or inf (a residual not computed yet)."""
    return v if math.isfinite(v) else None


@dataclass(frozen=True)
class TwinAlarmInfo:
    """One alarm (``sim.twin.TwinAlarm``): the signal, the fault (the test that named it:
    step, drift, gain), its statistic and threshold, the time of the row that crossed
    (loop time, s), and the fault's size in ``unit`` ("um" an offset, "ratio" a gain)."""

    signal: str
    fault: str
    value: float | None
    threshold: float | None
    t_s: float | None
    estimate: float | None
    unit: str


@dataclass(frozen=True)
class TwinActive:
    """An alarm not yet re-armed: its signal (a group, gauge_i or probes, while its rows
    are still naming it) and fault."""

    signal: str
    fault: str


@dataclass(frozen=True)
class TwinLevelInfo:
    """A test's statistic on one signal after the last batch, beside its threshold."""

    signal: str
    kind: str
    value: float | None
    threshold: float | None


@dataclass(frozen=True)
class TwinResidualNow:
    """The latest residuals (measured − twin): gauges and probes (µm), and the pose the
    probe residual maps to through the probes' rest Jacobian."""

    t_s: float
    gauge_um: tuple[float | None, float | None, float | None]
    probe_um: tuple[float | None, float | None, float | None]
    x_um: float | None
    y_um: float | None
    gamma_urad: float | None


@dataclass(frozen=True)
class TwinHistory:
    """The pose and probe residuals over time, decimated to ``HISTORY_HZ`` (loop time, s)."""

    t_s: list[float] = field(default_factory=list)
    x_um: list[float | None] = field(default_factory=list)
    y_um: list[float | None] = field(default_factory=list)
    gamma_urad: list[float | None] = field(default_factory=list)
    probe1_um: list[float | None] = field(default_factory=list)
    probe2_um: list[float | None] = field(default_factory=list)
    probe3_um: list[float | None] = field(default_factory=list)


@dataclass(frozen=True)
class TwinSummary:
    """What ``/api/health`` says of the twin (streamed, never a round trip)."""

    enabled: bool
    state: TwinStateName
    active: list[TwinActive] = field(default_factory=list)


@dataclass(frozen=True)
class TwinStatus:
    """The ``twin`` operation's answer."""

    enabled: bool
    state: TwinStateName
    halt_on_alarm: bool
    rows: int  # recorder rows the twin has read since it last started calibrating
    calibration_s: float  # the window it calibrates on
    residual: TwinResidualNow | None
    history: TwinHistory
    levels: list[TwinLevelInfo]
    active: list[TwinActive]
    recent: list[TwinAlarmInfo]
    cost_us_per_row: float | None  # the twin's CPU time per recorder row, on its thread
    error: str | None = None  # why the twin stopped watching (a bug: it is logged too)


OFF = TwinSummary(enabled=False, state="off")
