"""Read-only routes: health, the live state, the workspace at a given γ."""

from __future__ import annotations

import os
from typing import Annotated

from fastapi import APIRouter, Query
from fastapi.responses import Response

from server.common.errors import NotConnectedError
from server.common.run_specs import MAX_URAD
from server.common.settings import VERSION
from server.web_process.api.deps import EncoderDep, StageDep
from server.web_process.api.schemas import (
    HealthOut,
    StateOut,
    StorageOut,
    TwinHealthOut,
    WorkspaceOut,
)
from sim.workspace import extremes, section_xy_um

router = APIRouter(prefix="/api", tags=["state"])


@router.get("/health", response_model=HealthOut)
async def health(stage: StageDep) -> HealthOut:
    """Whether both processes, the loop, the stage and the storage are well, and why not."""
    processes = {"stage": stage.process(), "web": {"pid": os.getpid()}}
    storage = StorageOut(**stage.storage())
    try:
        s = stage.snapshot()
    except NotConnectedError as exc:  # the stage process is away: say why
        return HealthOut(
            status="disconnected", reason=str(exc), storage=storage, stage=None,
            version=VERSION, loop_running=False, clock=stage.clock, t_s=None,
            processes=processes,
        )  # fmt: skip
    failing = storage.error
    status = (
        "disconnected"
        if not s.connected
        else "fault"
        if s.fault
        else "storage_error"
        if failing
        else "halted"
        if s.halted
        else "ok"
    )
    info = stage.info
    return HealthOut(
        status=status,
        reason=failing if status == "storage_error" else s.fault,
        storage=storage,
        stage=info.kind,
        identity=info.identity,
        version=VERSION,
        loop_running=stage.running,
        clock=stage.clock,
        t_s=s.t_s,
        processes=processes,
        learned=info.learned,
        refusal=info.refusal,
        twin=TwinHealthOut.model_validate(stage.twin(), from_attributes=True),
    )


@router.get("/ping")
async def ping() -> dict[str, bool]:
    """The cheapest answer the console gives: this process is up (nothing else is read)."""
    return {"ok": True}


@router.get("/state", response_model=StateOut)
async def state(stage: StageDep, encoder: EncoderDep) -> Response:
    """The latest snapshot of the control loop."""
    return Response(encoder.encode(stage.snapshot()), media_type="application/json")


@router.get("/workspace", response_model=WorkspaceOut)
async def workspace(
    stage: StageDep,
    gamma_urad: Annotated[
        float, Query(ge=-MAX_URAD, le=MAX_URAD, allow_inf_nan=False, description="µrad")
    ] = 0.0,
) -> WorkspaceOut:
    """Stroke range, x/y/γ extremes, and the reachable x-y polygon at ``gamma_urad``."""
    kin, stroke = stage.kinematics, stage.info.stroke
    ext = extremes(kin, stroke)
    poly = section_xy_um(kin, stroke, gamma_urad)
    return WorkspaceOut(
        gamma_urad=gamma_urad,
        stroke_min_um=stroke.min_um,
        stroke_max_um=stroke.max_um,
        x_um=list(ext.x_um),
        y_um=list(ext.y_um),
        gamma_range_urad=list(ext.gamma_urad),
        polygon_xy_um=[[float(x), float(y)] for x, y in poly],
    )
