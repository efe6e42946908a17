"""Motion routes: move (optionally waiting), jog, dry-run check, loop mode, halt, reset.

Validation happens before anything moves: the schema rejects non-finite and mistyped
input (422), the loop refuses unreachable poses and a halted or faulted stage (409).
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from starlette.concurrency import run_in_threadpool

from server.api.convert import check_out, pose_out, state_dict
from server.api.deps import ClientDep, LoopDep
from server.api.schemas import (
    AckOut,
    CheckOut,
    ErrorOut,
    JogIn,
    LoopIn,
    MoveIn,
    MoveOut,
    PoseIn,
    StateOut,
)
from server.loop_api import LoopApi, controller_records
from sim.types import Pose

router = APIRouter(prefix="/api", tags=["motion"])

_REFUSED: dict[int | str, dict[str, Any]] = {
    409: {"model": ErrorOut, "description": "refused: unreachable, halted, faulted or held"},
    503: {"model": ErrorOut, "description": "the stage is not connected"},
}
_WAIT: dict[int | str, dict[str, Any]] = {
    408: {"model": ErrorOut, "description": "not on target within timeout_s"}
}


async def _moved(loop: LoopApi, pose: Pose, move_id: int, wait: bool, timeout_s: float) -> MoveOut:
    state = None
    if wait:
        snap = await run_in_threadpool(loop.wait_on_target, move_id, timeout_s)
        state = StateOut.model_validate(state_dict(snap))
    return MoveOut(
        move_id=move_id,
        setpoint=pose_out(pose),
        targets_um=list(loop.check(pose).l_um),
        waited=wait,
        state=state,
    )


@router.post("/move", response_model=MoveOut, responses={**_REFUSED, **_WAIT})
async def move(body: MoveIn, loop: LoopDep, client: ClientDep) -> MoveOut:
    """Absolute move of the setpoint; with ``wait``, answer once on target (408 on timeout).
    With ``controller_record``, the controller records the move at its servo rate too."""
    pose = body.pose()
    if body.controller_record:
        move_id = controller_records(loop).request_recorded_move(pose, client)
    else:
        move_id = loop.request_move(pose, client)
    return await _moved(loop, pose, move_id, body.wait, body.timeout_s)


@router.post("/jog", response_model=MoveOut, responses=_REFUSED)
async def jog(body: JogIn, loop: LoopDep, client: ClientDep) -> MoveOut:
    """Relative move of the setpoint along one axis (µm for x, y; µrad for gamma)."""
    pose, move_id = loop.request_jog(body.axis, body.step, client)
    return await _moved(loop, pose, move_id, False, 0.0)


@router.post("/check", response_model=CheckOut)
async def check(body: PoseIn, loop: LoopDep) -> CheckOut:
    """Dry run (PI's VMO?): reachable or not, the actuator targets, the limiting actuator."""
    return check_out(loop.check(body.pose()))


@router.put("/loop", response_model=AckOut)
async def set_loop(body: LoopIn, loop: LoopDep, client: ClientDep) -> AckOut:
    """Switch the end-effector loop: open (strain gauges only) or closed (eddy current)."""
    loop.set_mode(body.mode, client)
    return AckOut(message=f"end-effector loop {body.mode}")


@router.post("/halt", response_model=AckOut)
async def halt(loop: LoopDep, client: ClientDep) -> AckOut:
    """Stop where the stage is. Always accepted; motion is refused until a reset."""
    loop.halt(client)
    return AckOut(message="halted; POST /api/reset to resume")


@router.post("/reset", response_model=AckOut, responses={503: _REFUSED[503]})
async def reset(loop: LoopDep, client: ClientDep) -> AckOut:
    """Clear a halt or a fault; the setpoint becomes where the stage stands."""
    loop.reset(client)
    return AckOut(message="reset: the setpoint is the current position")
