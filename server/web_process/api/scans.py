"""Scan routes: verify a path against the stage's limits, run it, follow it, export it.

Verification (``sim.scan.verify``) runs here, in the web process and off its event loop,
never in the stage process whose interpreter the real-time loop shares. It uses the
kinematics in force and its version, the stage's stroke and the plan of how the stage
follows a path (``server.common.scan_plan``: the loop's rate and servo, or the wave
generator's); the stage process refuses a scan verified against another version. A path
that breaks a limit moves nothing: 409 with the violations, each naming its limit, the
PZT or axis, where on the path, and the time scale that would fit.
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, HTTPException, Path, Request
from fastapi.responses import FileResponse, JSONResponse
from pydantic import BaseModel, Field
from starlette.concurrency import run_in_threadpool

from server.common.calibrations import kinematics_from_wire
from server.common.scan_plan import MAX_SCAN_S, plan_scan
from server.common.scan_specs import ScanIn
from server.common.store import Store, scan_files
from server.web_process.api.deps import ClientDep, StageDep, StoreDep
from server.web_process.api.schemas import AckOut, ErrorOut
from server.wire import ops
from server.wire.port import StagePort
from sim.scan import build_path, verify
from sim.types import FloatArray

router = APIRouter(prefix="/api/scans", tags=["scans"])

ScanId = Annotated[int, Path(ge=1, le=2**62)]
_NOT_FOUND: dict[int | str, dict[str, Any]] = {404: {"description": "no such scan"}}


class ScanCreatedOut(BaseModel):
    id: int


class VerificationOut(BaseModel):
    """What verification says (``sim.scan.Verification.to_dict``) and how the stage follows
    the path (``plan``: stream or wave generator, its rate)."""

    ok: bool
    violations: list[dict[str, Any]]
    time_scale: float | None = Field(description="how many times slower the path fits")
    worst: dict[str, Any] = Field(description="the peak using most of its limit")
    peaks: list[dict[str, Any]]
    limits: dict[str, Any]
    servo: dict[str, Any]
    plan: dict[str, Any]
    feedforward: bool
    rate_hz: float
    check_rate_hz: float
    duration_s: float
    stage: str
    kinematics_version: int


class RefusedScanOut(BaseModel):
    """A path that breaks a limit (``ScanRefused``, with the verification), or a stage that
    refuses any scan now (held, halted, faulted: the error's class, no verification)."""

    detail: str
    error: str
    violations: list[dict[str, Any]] = Field(default_factory=list)
    time_scale: float | None = None
    verification: VerificationOut | None = None


class ScanOut(BaseModel):
    """A scan: its status and progress, and once it ends ``summary`` and ``lines[]``
    (``rms_true_um`` and the other truth figures null on a stage that cannot know it)."""

    id: int
    status: str
    params: dict[str, Any]
    source: str
    stage: str
    method: str | None
    created_s: float
    finished_s: float | None
    message: str | None
    progress: dict[str, Any]
    summary: dict[str, Any] | None
    lines: list[dict[str, Any]] = Field(default_factory=list)
    samples: int | None = Field(None, description="samples of the path followed")
    skipped: int | None = Field(None, description="of them passed over after a late tick")


async def verification(stage: StagePort, body: ScanIn) -> dict[str, Any]:
    """Verify ``body``'s path for this stage (module docstring); JSON-ready."""
    wire = await stage.call(ops.KINEMATICS, ops.NoArgs())
    kin = kinematics_from_wire(wire)
    plan = plan_scan(stage.info, stage.rate_hz)

    def check() -> dict[str, Any]:
        spec = body.to_spec()
        duration = build_path(spec).duration_s
        if duration > MAX_SCAN_S:  # refused before a grid of hours is evaluated
            return {"ok": False, "violations": [_too_long(duration)], "time_scale": None,
                    "worst": {}, "peaks": [], "limits": {}, "servo": plan.servo.to_dict(),
                    "feedforward": body.feedforward, "rate_hz": plan.rate_hz,
                    "check_rate_hz": plan.rate_hz, "duration_s": duration}  # fmt: skip
        v = verify(spec, plan.rate_hz, feedforward=body.feedforward, model=kin.exact,
                   stroke=stage.info.stroke, servo=plan.servo)  # fmt: skip
        return v.to_dict()

    out = await run_in_threadpool(check)
    out.update(plan=plan.to_dict(), stage=stage.info.kind, kinematics_version=wire["version"])
    return out


def _too_long(duration_s: float) -> dict[str, Any]:
    message = (f"the path lasts {duration_s:.1f} s, more than the {MAX_SCAN_S:g} s the console "
               "records: fewer lines or a faster line rate")  # fmt: skip
    return {"limit": "duration", "element": "path", "value": duration_s,
            "limit_value": MAX_SCAN_S, "unit": "s", "where": None, "time_scale": None,
            "message": message}  # fmt: skip


def _refused(v: dict[str, Any]) -> JSONResponse:
    s = v["time_scale"]
    fix = "no time scale fits it" if s is None else f"it fits {s:g} times slower"
    words = "; ".join(x["message"] for x in v["violations"])
    body = {"detail": f"scan refused ({fix}): {words}", "error": "ScanRefused",
            "violations": v["violations"], "time_scale": s, "verification": v}  # fmt: skip
    return JSONResponse(body, status_code=409)


@router.post(
    "",
    status_code=201,
    response_model=ScanCreatedOut,
    responses={
        200: {"model": VerificationOut, "description": "verify_only: the verification"},
        409: {"model": RefusedScanOut, "description": "a limit broken, or the stage refuses"},
        413: {"model": ErrorOut, "description": "the body is over the console's 64 kB"},
        503: {"model": ErrorOut, "description": "the stage or the store is not available"},
    },
)
async def start_scan(body: ScanIn, stage: StageDep, client: ClientDep, request: Request) -> Any:
    """Verify a scan path; with ``verify_only`` answer that (200), else run it (201)."""
    v = await verification(stage, body)
    if body.verify_only:
        return JSONResponse(v, status_code=200)
    if not v["ok"]:
        return _refused(v)
    args = ops.ScanStartArgs(body, client, int(v["kinematics_version"]))
    scan_id = await stage.call(ops.SCAN_START, args)
    scene = request.app.state.scene
    if scene is not None:  # the 3D view draws the path while the scan holds the stage
        scene.show_scan(scan_id, await run_in_threadpool(_path_xy_um, body))
    return ScanCreatedOut(id=scan_id)


_PATH_SAMPLES = 4000  # enough for 100 raster lines to read as lines at any exaggeration


def _path_xy_um(body: ScanIn) -> FloatArray:
    """The path's x-y (µm) at evenly spaced times, for the 3D view."""
    path = build_path(body.to_spec())
    position, _, _ = path.evaluate(np.linspace(0.0, path.duration_s, _PATH_SAMPLES))
    return np.ascontiguousarray(position[:, :2])


@router.get("", response_model=list[ScanOut])
def list_scans(store: StoreDep) -> list[dict[str, Any]]:
    """Past and current scans, newest first (their ``lines`` left empty)."""
    return store.scans()


def _scan(store: Store, scan_id: int) -> dict[str, Any]:
    rec = store.scan(scan_id)
    if rec is None:
        raise HTTPException(404, f"no scan {scan_id}")
    return rec


@router.get("/{scan_id}", response_model=ScanOut, responses=_NOT_FOUND)
def get_scan(scan_id: ScanId, store: StoreDep) -> dict[str, Any]:
    """A scan's status, progress, summary and per-line tracking error."""
    return _scan(store, scan_id)


def _file(store: Store, scan_id: int, which: int, media: str) -> FileResponse:
    _scan(store, scan_id)
    path = scan_files(store.path.parent, scan_id)[which]
    if not path.is_file():
        raise HTTPException(404, f"scan {scan_id} has no samples (yet): written when it ends")
    return FileResponse(path, media_type=media, filename=path.name)


@router.get(
    "/{scan_id}/csv",
    response_class=FileResponse,
    responses={200: {"content": {"text/csv": {}}}, **_NOT_FOUND},
)
def scan_csv(scan_id: ScanId, store: StoreDep) -> FileResponse:
    """The scan's samples as CSV: commanded, measured, true (simulator) pose, targets."""
    return _file(store, scan_id, 1, "text/csv")


@router.get(
    "/{scan_id}/trace.h5",
    response_class=FileResponse,
    responses={200: {"content": {"application/x-hdf5": {}}}, **_NOT_FOUND},
)
def scan_trace(scan_id: ScanId, store: StoreDep) -> FileResponse:
    """The scan as HDF5: groups samples, segments, trace (and controller), units as attributes."""
    return _file(store, scan_id, 0, "application/x-hdf5")


@router.post("/{scan_id}/stop", response_model=AckOut, responses=_NOT_FOUND)
async def stop_scan(scan_id: ScanId, stage: StageDep, store: StoreDep, client: ClientDep) -> AckOut:
    """End a scan where it is (the stage holds there); a finished scan is left as it is."""
    await run_in_threadpool(_scan, store, scan_id)
    if await stage.call(ops.SCAN_STOP, ops.ScanStopArgs(scan_id, client)):
        return AckOut(message=f"scan {scan_id} stopping")
    return AckOut(ok=False, message=f"scan {scan_id} is not running")
