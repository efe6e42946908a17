"""The digital twin beside the stage: its state, residuals, tests and alarms.

The stage process runs the twin (``server.stage_process.twin_watch``); this route asks it
through the ``twin`` operation. Its alarms also arrive as ``twin_alarm`` events
(``GET /api/events``, ``/ws``), and ``/api/health`` names the active ones.
"""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query
from pydantic import BaseModel, Field

from server.common.twin_status import TwinStatus
from server.web_process.api.deps import StageDep
from server.web_process.api.schemas import TwinActiveOut
from server.wire import ops

router = APIRouter(prefix="/api", tags=["twin"])

Maybe = float | None


class TwinAlarmOut(BaseModel):
    signal: str = Field(description="gauge_1…3, probe_1…3, pzt_1…3 or stiffness")
    fault: str = Field(description="the test that named it: step, drift or gain")
    value: Maybe = Field(description="the test's statistic (a step's NIS, a drift's CUSUM in σ, "
                         "a gain's estimate)")  # fmt: skip
    threshold: Maybe = Field(description="what the statistic crossed")
    t_s: Maybe = Field(description="loop time of the row that crossed, s")
    estimate: Maybe = Field(description="the fault's size, in unit")
    unit: str = Field(description="um for an offset, ratio for a gain (-0.05: 5 % less)")


class TwinLevelOut(BaseModel):
    signal: str
    kind: str = Field(description="step, drift or gain")
    value: Maybe = Field(description="the statistic after the last batch")
    threshold: Maybe


class TwinResidualOut(BaseModel):
    t_s: float = Field(description="loop time of the latest row, s")
    gauge_um: list[Maybe] = Field(min_length=3, max_length=3, description="gauges 1-3, µm")
    probe_um: list[Maybe] = Field(min_length=3, max_length=3, description="probes 1-3, µm")
    x_um: Maybe
    y_um: Maybe
    gamma_urad: Maybe


class TwinHistoryOut(BaseModel):
    """The residuals over time (measured − twin), 100 samples a second, the last 30 s."""

    t_s: list[float]
    x_um: list[Maybe]
    y_um: list[Maybe]
    gamma_urad: list[Maybe]
    probe1_um: list[Maybe]
    probe2_um: list[Maybe]
    probe3_um: list[Maybe]


class TwinOut(BaseModel):
    enabled: bool = Field(description="false: the console runs without a twin")
    state: Literal["off", "calibrating", "monitoring"]
    halt_on_alarm: bool
    rows: int = Field(description="recorder rows read since it last began calibrating")
    calibration_s: float = Field(description="the normal operation it learns the stage on, s")
    residual: TwinResidualOut | None = Field(description="the latest residuals (monitoring)")
    history: TwinHistoryOut
    levels: list[TwinLevelOut] = Field(description="each test's statistic and threshold")
    active: list[TwinActiveOut] = Field(description="alarms not yet re-armed")
    recent: list[TwinAlarmOut] = Field(description="the last 50 alarms, newest last")
    cost_us_per_row: Maybe = Field(description="the twin's CPU time per tick's row, µs")
    error: str | None = Field(None, description="why the twin stopped watching")


def twin_out(status: TwinStatus) -> TwinOut:
    return TwinOut.model_validate(status, from_attributes=True)


@router.get("/twin", response_model=TwinOut)
async def twin(
    stage: StageDep,
    since_s: Annotated[
        float | None,
        Query(allow_inf_nan=False, description="only the history after this loop time, s"),
    ] = None,
) -> TwinOut:
    """The digital twin: state, residuals, its tests' levels and thresholds, alarms."""
    return twin_out(await stage.call(ops.TWIN, ops.TwinArgs(since_s)))
