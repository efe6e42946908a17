"""Motion routes: move (optionally waiting), jog, dry-run check, loop mode, halt, reset.

Validation happens before anything moves: the schema rejects non-finite and mistyped
input (422), the loop refuses unreachable poses and a halted or faulted stage (409).
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from server.common.run_specs import PoseIn
from server.web_process.api.convert import check_out, pose_out, state_dict
from server.web_process.api.deps import ClientDep, StageDep
from server.web_process.api.schemas import (
    AckOut,
    CheckOut,
    ErrorOut,
    JogIn,
    LoopIn,
    MoveIn,
    MoveOut,
    ServoIn,
    ServoOut,
    StateOut,
)
from server.wire import ops
from server.wire.port import StagePort
from sim.types import Pose

router = APIRouter(prefix="/api", tags=["motion"])

_REFUSED: dict[int | str, dict[str, Any]] = {
    409: {"model": ErrorOut, "description": "refused: unreachable, halted, faulted or held"},
    503: {"model": ErrorOut, "description": "the stage is not connected"},
}
_WAIT: dict[int | str, dict[str, Any]] = {
    408: {"model": ErrorOut, "description": "not on target within timeout_s"}
}


async def _moved(
    stage: StagePort, pose: Pose, move_id: int, wait: bool, timeout_s: float
) -> MoveOut:
    state = None
    if wait:
        snap = await stage.call(ops.WAIT_ON_TARGET, ops.WaitArgs(move_id, timeout_s))
        state = StateOut.model_validate(state_dict(snap))
    return MoveOut(
        move_id=move_id,
        setpoint=pose_out(pose),
        targets_um=list(stage.check(pose).l_um),
        waited=wait,
        state=state,
    )


@router.post("/move", response_model=MoveOut, responses={**_REFUSED, **_WAIT})
async def move(body: MoveIn, stage: StageDep, client: ClientDep) -> MoveOut:
    """Absolute move of the setpoint; with ``wait``, answer once on target (408 on timeout).
    With ``controller_record``, the controller records the move at its servo rate too."""
    pose = body.pose()
    args = ops.MoveArgs(pose, client, controller_record=body.controller_record)
    move_id = await stage.call(ops.MOVE, args)
    return await _moved(stage, pose, move_id, body.wait, body.timeout_s)


@router.post("/jog", response_model=MoveOut, responses=_REFUSED)
async def jog(body: JogIn, stage: StageDep, client: ClientDep) -> MoveOut:
    """Relative move of the setpoint along one axis (µm for x, y; µrad for gamma)."""
    moved = await stage.call(ops.JOG, ops.JogArgs(body.axis, body.step, client))
    return await _moved(stage, moved.pose, moved.move_id, False, 0.0)


@router.post("/check", response_model=CheckOut)
async def check(body: PoseIn, stage: StageDep) -> CheckOut:
    """Dry run (PI's VMO?): reachable or not, the actuator targets, the limiting actuator."""
    return check_out(stage.check(body.pose()))


@router.put("/loop", response_model=AckOut, responses=_REFUSED)
async def set_loop(body: LoopIn, stage: StageDep, client: ClientDep) -> AckOut:
    """Switch the end-effector loop: open (strain gauges only) or closed (eddy current)."""
    await stage.call(ops.SET_MODE, ops.ModeArgs(body.mode, client))
    return AckOut(message=f"end-effector loop {body.mode}")


_SERVO: dict[int | str, dict[str, Any]] = {
    **_REFUSED,
    409: {"model": ErrorOut, "description": "refused: not halted, held, or not in control"},
    502: {"model": ErrorOut, "description": "the controller refused the switch (its error)"},
}


@router.put("/servo", response_model=ServoOut, responses=_SERVO)
async def set_servo(body: ServoIn, stage: StageDep, client: ClientDep) -> ServoOut:
    """Switch the inner servo of PZTs on or off (GCS's SVO), only while halted or faulted:
    off, a PZT holds its voltage; on, it holds where it stands. Reset needs every servo on."""
    done = await stage.call(ops.SET_SERVO, ops.ServoArgs(tuple(body.pzt), body.on, client))
    names = " and ".join(str(n) for n in sorted(body.pzt))
    state = "on" if body.on else "off"
    return ServoOut(message=f"servo of PZT {names} {state}", servo_on=list(done.servo_on))


@router.post("/halt", response_model=AckOut, responses={503: _REFUSED[503]})
async def halt(stage: StageDep, client: ClientDep) -> AckOut:
    """Stop where the stage is. Always accepted; motion is refused until a reset."""
    await stage.halt(client)
    return AckOut(message="halted; POST /api/reset to resume")


@router.post("/reset", response_model=AckOut, responses=_REFUSED)
async def reset(stage: StageDep, client: ClientDep) -> AckOut:
    """Clear a halt or a fault; the setpoint becomes where the stage stands."""
    await stage.call(ops.RESET, ops.Source(client))
    return AckOut(message="reset: the setpoint is the current position")
