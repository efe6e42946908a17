"""The data recorder: a move's step response, and any window of the last minute of ticks."""

from __future__ import annotations

import csv
import io
import math
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, HTTPException, Path, Query
from fastapi.exceptions import RequestValidationError
from fastapi.responses import PlainTextResponse, Response
from starlette.concurrency import run_in_threadpool

from server.common.columns import COLUMNS
from server.common.stage_info import ControllerRecord
from server.web_process.api.deps import StageDep
from server.wire import ops
from sim.types import FloatArray

router = APIRouter(prefix="/api", tags=["recorder"])

_NAME = "(" + "|".join(COLUMNS) + ")"
_COLUMNS_PATTERN = f"^{_NAME}(,{_NAME})*$"


def _columns(names: list[str], rows: FloatArray) -> dict[str, list[float | None]]:
    """Column lists for JSON: NaN (a sensor that is absent, a term not yet defined) is null."""
    return {
        name: [None if math.isnan(v) else v for v in rows[:, i].tolist()]
        for i, name in enumerate(names)
    }


def _csv(names: list[str], rows: FloatArray) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(names)
    writer.writerows(["" if math.isnan(v) else repr(v) for v in row] for row in rows.tolist())
    return out.getvalue()


@router.get("/moves/{move_id}/trace", responses={404: {"description": "not in the last 60 s"}})
async def move_trace(move_id: Annotated[int, Path(ge=1, le=2**62)], stage: StageDep) -> Any:
    """A move's recorded ticks, from its command to on target plus 20 ms (at most 2 s).

    A move that asked for ``controller_record`` also carries ``controller``: the
    controller's own rows at its servo rate, ``complete`` false while they are still
    being read (a chunk per tick after the move is on target plus 20 ms): ask again."""
    found = await stage.call(ops.MOVE_TRACE, ops.MoveIdArgs(move_id))
    if found is None:
        raise HTTPException(404, f"move {move_id} is not in the recorder (the last 60 s)")
    names, rows = found
    settled = bool(len(rows)) and bool(np.nanmax(rows[:, names.index("on_target_bool")]) > 0.5)
    out: dict[str, Any] = {
        "move_id": move_id,
        "rate_hz": stage.rate_hz,
        "settled": settled,
        "columns": _columns(names, rows),
    }
    if stage.info.controller_record_hz > 0:
        record = await stage.call(ops.CONTROLLER_RECORD, ops.MoveIdArgs(move_id))
        if record is not None:
            out["controller"] = await run_in_threadpool(_controller_block, record)
    return out


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None


def _controller_block(rec: ControllerRecord) -> dict[str, Any]:
    """The controller's own record: its rows so far, ``t_s`` on the console's clock."""
    rows = rec.values
    times = rec.times_s() if len(rows) else np.empty(0)
    columns = {"t_s": times.tolist(), **_columns(list(rec.names), rows)}
    return {
        "state": rec.state,  # pending, armed (recording), reading, complete, failed, cancelled
        "complete": rec.complete,
        "error": rec.error,
        "rate_hz": _finite(rec.rate_hz),
        "points": rec.points,
        "points_read": len(rows),
        "t0_s": _finite(rec.t0_s),
        "t0_uncertainty_s": _finite(rec.t0_uncertainty_s),
        "sources": dict(zip(rec.names, rec.sources, strict=False)),
        "columns": columns,
    }


@router.get("/recorder", response_model=None, responses={200: {"content": {"text/csv": {}}}})
async def recorder(
    stage: StageDep,
    since_s: Annotated[float | None, Query(allow_inf_nan=False, description="loop time, s")] = None,
    until_s: Annotated[float | None, Query(allow_inf_nan=False, description="loop time, s")] = None,
    columns: Annotated[
        str | None, Query(max_length=4000, pattern=_COLUMNS_PATTERN, description="comma-separated")
    ] = None,
    format: Annotated[str, Query(pattern="^(json|csv)$")] = "json",
) -> Response | dict[str, Any]:
    """Recorded ticks with ``t_s`` in [since_s, until_s], as JSON columns or CSV."""
    wanted = None
    if columns:  # each once, t_s first: a column repeated a thousand times is asked once
        wanted = list(dict.fromkeys(["t_s", *(c.strip() for c in columns.split(",") if c.strip())]))
    try:
        window = await stage.call(ops.RECORDER_WINDOW, ops.WindowArgs(since_s, until_s, wanted))
    except ValueError as exc:  # a window the recorder cannot give (the query said a bad one)
        reason = {"type": "value_error", "loc": ["query", "columns"], "msg": str(exc)}
        raise RequestValidationError([reason]) from exc
    names, rows, every = window.names, window.rows, window.every
    if format == "csv":
        body = await run_in_threadpool(_csv, names, rows)
        return PlainTextResponse(
            body,
            media_type="text/csv",
            headers={"Content-Disposition": 'attachment; filename="recorder.csv"'},
        )
    return {
        "rate_hz": stage.rate_hz / every,
        "decimation": every,
        "columns": await run_in_threadpool(_columns, names, rows),
    }
