"""Dependencies of the routers as named type aliases, read from ``app.state``.

They are ``async`` on purpose: FastAPI runs a plain ``def`` dependency in its thread
pool, which costs more than the whole of a state read.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends
from starlette.requests import HTTPConnection

from server.common.settings import Settings
from server.common.store import Store
from server.web_process import identity
from server.web_process.api.convert import StateEncoder
from server.wire.port import StagePort


async def get_stage(conn: HTTPConnection) -> StagePort:
    stage: StagePort = conn.app.state.stage
    return stage


async def get_store(conn: HTTPConnection) -> Store:
    store: Store = conn.app.state.store
    return store


async def get_settings(conn: HTTPConnection) -> Settings:
    settings: Settings = conn.app.state.settings
    return settings


async def get_encoder(conn: HTTPConnection) -> StateEncoder:
    encoder: StateEncoder = conn.app.state.state_encoder
    return encoder


async def client_name(conn: HTTPConnection) -> str:
    """Who asked, for control and the event log (``server.common.identity``): the
    operator's name or ``script:<address>``, labelled with an ``X-Client`` header if given."""
    settings: Settings = conn.app.state.settings
    return identity.source(conn, settings.port)


StageDep = Annotated[StagePort, Depends(get_stage)]
StoreDep = Annotated[Store, Depends(get_store)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
EncoderDep = Annotated[StateEncoder, Depends(get_encoder)]
ClientDep = Annotated[str, Depends(client_name)]
