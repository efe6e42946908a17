"""Control routes: who is in control, taking it (explicitly from another), giving it up.

One operator is in control at a time (``server.stage_process.gate.Gate``); the others observe. A
page names its operator once, here, and the name rides in a port-scoped cookie on every
later request of the page, its websocket and its 3D view. Every change is an event
(``control``) on the stream, so the one who lost control sees who took it.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Response
from pydantic import BaseModel, ConfigDict, Field

from server.common import identity
from server.web_process.api.deps import ClientDep, SettingsDep, StageDep
from server.web_process.api.schemas import AckOut, ErrorOut
from server.wire import ops
from server.wire.port import StagePort

router = APIRouter(prefix="/api/control", tags=["control"])

_HELD: dict[int | str, dict[str, Any]] = {
    409: {"model": ErrorOut, "description": "another operator is in control (use force)"}
}


class ControlOut(BaseModel):
    holder: str | None = Field(description="the operator in control, None when free")
    run: str | None = Field(description="the run holding the stage, if any")
    you: str = Field(description="how the console identifies this client")


class ClaimIn(BaseModel):
    """Take control; ``name`` (once per page) names this browser's operator."""

    model_config = ConfigDict(strict=True, extra="forbid")

    name: Annotated[str | None, Field(pattern=identity.NAME_PATTERN.pattern)] = None
    force: bool = Field(False, description="take control from another holder (logged)")


async def _out(stage: StagePort, you: str) -> ControlOut:
    active = await stage.call(ops.RUN_ACTIVE, ops.NoArgs())
    return ControlOut(
        holder=await stage.call(ops.CONTROL_HOLDER, ops.NoArgs()),
        run=None if active is None else f"run:{active}",
        you=identity.holder_of(you),
    )


@router.get("", response_model=ControlOut)
async def control(stage: StageDep, client: ClientDep) -> ControlOut:
    """Who is in control, which run holds the stage, and who this client is."""
    return await _out(stage, client)


@router.post("/claim", response_model=ControlOut, responses=_HELD)
async def claim(
    stage: StageDep,
    client: ClientDep,
    settings: SettingsDep,
    response: Response,
    body: Annotated[ClaimIn | None, Body()] = None,
) -> ControlOut:
    """Take control (free, or with ``force`` from another); with ``name``, name yourself."""
    body = body if body is not None else ClaimIn()
    source = client
    if body.name is not None:
        _, _, label = client.partition("#")
        source = f"{body.name}#{label}" if label else body.name
        response.set_cookie(
            identity.operator_cookie(settings.port),
            body.name,
            path="/",
            httponly=True,
            samesite="strict",
        )
    await stage.call(ops.CLAIM_CONTROL, ops.ClaimArgs(source, force=body.force))
    return await _out(stage, source)


@router.post("/release", response_model=AckOut)
async def release(stage: StageDep, client: ClientDep) -> AckOut:
    """Give control up; answered ``ok: false`` when you do not hold it."""
    if await stage.call(ops.RELEASE_CONTROL, ops.Source(client)):
        return AckOut(message="control released")
    return AckOut(ok=False, message=f"{identity.holder_of(client)} does not hold control")
