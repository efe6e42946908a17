"""Run routes: start the Tables II/III protocol on the live stage, follow it, export it."""

from __future__ import annotations

import csv
import datetime
import io
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Path
from fastapi.responses import FileResponse, JSONResponse, PlainTextResponse
from starlette.concurrency import run_in_threadpool

from server.common.run_specs import CalibrateRunIn, RunSpec
from server.common.store import RunRecord, Store, trace_path
from server.common.tables import mean_abs_errors
from server.web_process.api.deps import ClientDep, StageDep, StoreDep
from server.web_process.api.schemas import (
    AckOut,
    ErrorOut,
    PoseOut,
    RunCreatedOut,
    RunOut,
    RunSummaryOut,
)
from server.wire import ops
from sim import paper

router = APIRouter(prefix="/api/runs", tags=["runs"])

RunId = Annotated[int, Path(ge=1, le=2**62)]
_NOT_FOUND: dict[int | str, dict[str, Any]] = {404: {"description": "no such run"}}


def _summary(rec: RunRecord, n_points: int) -> dict[str, Any]:
    return {
        "id": rec.id,
        "kind": rec.kind,
        "status": rec.status,
        "n": rec.params.get("n"),
        "seed": rec.params.get("seed"),
        "loop": rec.params.get("loop"),
        "params": rec.params,
        "source": rec.source,
        "created_s": rec.created_s,
        "finished_s": rec.finished_s,
        "message": rec.message,
        "points_done": n_points,
    }


def _record(store: Store, run_id: int) -> RunRecord:
    rec = store.run(run_id)
    if rec is None:
        raise HTTPException(404, f"no run {run_id}")
    return rec


_BUSY: dict[int | str, dict[str, Any]] = {
    409: {"model": ErrorOut},
    503: {"model": ErrorOut, "description": "the store cannot be written"},
}


@router.post("", response_model=RunCreatedOut, status_code=201, responses=_BUSY)
async def start_run(body: RunSpec, stage: StageDep, client: ClientDep) -> RunCreatedOut:
    """Start a run of one protocol (random_points, sweep, step, calibrate) on the live stage."""
    if isinstance(body, CalibrateRunIn) and body.design == "sweeps" and body.model == "quadratic":
        why = (
            "single-PZT sweeps cannot identify the quadratic model's cross terms: use design random"
        )
        return JSONResponse(  # type: ignore[return-value]
            {"detail": why, "error": "DesignCannotIdentify", "violations": []}, status_code=409
        )
    return RunCreatedOut(id=await stage.call(ops.RUN_START, ops.RunStartArgs(body, client)))


@router.get("", response_model=list[RunSummaryOut])
def list_runs(store: StoreDep) -> list[dict[str, Any]]:
    """Past and current runs, newest first."""
    return [_summary(r, store.count_points(r.id)) for r in store.runs()]


@router.get("/{run_id}", response_model=RunOut, responses=_NOT_FOUND)
def get_run(run_id: RunId, store: StoreDep) -> dict[str, Any]:
    """A run's status, its points so far and the averages beside the paper's Table III."""
    rec = _record(store, run_id)
    points = store.points(run_id)
    paper_means = {mode: PoseOut(**errors) for mode, errors in paper.TABLE3_MEAN_ABS_ERROR.items()}
    means = mean_abs_errors(points)
    return {
        **_summary(rec, len(points)),
        "points": points,
        "mean_abs_error": means["measured"],
        "mean_true_abs_error": means["true"],
        "paper_mean_abs_error": paper_means,
        "result": store.result(run_id),
    }


@router.get(
    "/{run_id}/csv",
    response_class=PlainTextResponse,
    responses={200: {"content": {"text/csv": {}}}, **_NOT_FOUND},
)
def run_csv(run_id: RunId, store: StoreDep) -> PlainTextResponse:
    """The run's points as CSV: the run's metadata, then one column per unit-suffixed field."""
    rec = _record(store, run_id)
    return PlainTextResponse(
        csv_with_metadata(store, rec),
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="run-{run_id}.csv"'},
    )


@router.get(
    "/{run_id}/trace.h5",
    response_class=FileResponse,
    responses={200: {"content": {"application/x-hdf5": {}}}, **_NOT_FOUND},
)
def run_trace(run_id: RunId, store: StoreDep) -> FileResponse:
    """The run's servo-rate trace as HDF5: group ``trace``, one dataset per unit-named column."""
    _record(store, run_id)
    path = trace_path(store.path.parent, run_id)
    if not path.is_file():
        raise HTTPException(404, f"run {run_id} has no trace (yet): it is written when it ends")
    return FileResponse(path, media_type="application/x-hdf5", filename=f"run-{run_id}.h5")


@router.post("/{run_id}/cancel", response_model=AckOut, responses=_NOT_FOUND)
async def cancel_run(run_id: RunId, stage: StageDep, store: StoreDep, client: ClientDep) -> AckOut:
    """Stop a run after its current point; a finished run is left as it is."""
    await run_in_threadpool(_record, store, run_id)
    if await stage.call(ops.RUN_CANCEL, ops.RunCancelArgs(run_id, client)):
        return AckOut(message=f"run {run_id} cancelling")
    return AckOut(ok=False, message=f"run {run_id} is not running")


def _stage_of(store: Store, created_s: float) -> str:
    """The stage the run was taken on: that of the last server start before it."""
    starts = [e for e in store.events(1000) if e["kind"] == "server_start"]
    earlier = [e for e in starts if e["wall_s"] <= created_s]
    return str(earlier[0]["data"].get("stage", "unknown")) if earlier else "unknown"


def csv_with_metadata(store: Store, rec: RunRecord) -> str:
    """Every row led by the run's id, seed, loop modes, start date (UTC) and stage.

    Columns rather than comment lines, so any CSV reader (MATLAB, pandas, a spreadsheet)
    keeps them without options.
    """
    started = datetime.datetime.fromtimestamp(rec.created_s, datetime.UTC)
    meta = {
        "run_id": rec.id,
        "seed": rec.params.get("seed"),
        "loops": rec.params.get("loop"),
        "started_utc": started.isoformat(timespec="seconds"),
        "stage": _stage_of(store, rec.created_s),
    }
    reader = csv.DictReader(io.StringIO(store.points_csv(rec.id)))
    rows = list(reader)
    fields = list(reader.fieldnames or [])
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=[*meta, *fields], lineterminator="\n")
    writer.writeheader()
    writer.writerows({**meta, **row} for row in rows)
    return buf.getvalue()
