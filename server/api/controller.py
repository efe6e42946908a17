"""Controller parameters: read them, change them (validated, persisted, logged)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, HTTPException
from pydantic import StrictFloat, StrictInt

from server.api.deps import ClientDep, LoopDep
from server.loop import READ_ONLY_PARAMETERS

router = APIRouter(prefix="/api", tags=["controller"])

Changes = Annotated[
    dict[str, StrictFloat | StrictInt],
    Body(
        description="parameters to change, unit-suffixed as GET answers them; others keep",
        examples=[{"ki_per_s": 250.0, "tolerance_x_um": 0.05, "settle_window_s": 0.003}],
    ),
]


def _answer(parameters: dict[str, Any]) -> dict[str, Any]:
    return {"parameters": parameters, "read_only": sorted(READ_ONLY_PARAMETERS)}


@router.get("/controller")
async def get_controller(loop: LoopDep) -> dict[str, Any]:
    """Gains, shaping, estimator, on-target tolerance (GCS 0x07000900) and settle window."""
    return _answer(loop.controller_parameters())


@router.put("/controller", responses={422: {"description": "unknown, read-only or unstable"}})
async def put_controller(changes: Changes, loop: LoopDep, client: ClientDep) -> dict[str, Any]:
    """Change parameters; a set with a closed-loop pole outside the unit circle is refused."""
    if not changes:
        raise HTTPException(422, "give at least one parameter to change")
    try:
        return _answer(loop.configure_controller(changes, client))
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from exc
