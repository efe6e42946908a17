"""Dependencies of the routers as named type aliases, read from ``app.state``.

They are ``async`` on purpose: FastAPI runs a plain ``def`` dependency in its thread
pool, which costs more than the whole of a state read.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends
from starlette.requests import HTTPConnection

from server import identity
from server.api.convert import StateEncoder
from server.loop_api import LoopApi, RunsApi
from server.settings import Settings
from server.store import Store


async def get_loop(conn: HTTPConnection) -> LoopApi:
    loop: LoopApi = conn.app.state.loop
    return loop


async def get_store(conn: HTTPConnection) -> Store:
    store: Store = conn.app.state.store
    return store


async def get_runs(conn: HTTPConnection) -> RunsApi:
    runs: RunsApi = conn.app.state.runs
    return runs


async def get_settings(conn: HTTPConnection) -> Settings:
    settings: Settings = conn.app.state.settings
    return settings


async def get_encoder(conn: HTTPConnection) -> StateEncoder:
    encoder: StateEncoder = conn.app.state.state_encoder
    return encoder


async def client_name(conn: HTTPConnection) -> str:
    """Who asked, for control and the event log (``server.identity``): the operator's name
    or ``script:<address>``, labelled with an ``X-Client`` header if given."""
    settings: Settings = conn.app.state.settings
    return identity.source(conn, settings.port)


LoopDep = Annotated[LoopApi, Depends(get_loop)]
StoreDep = Annotated[Store, Depends(get_store)]
RunsDep = Annotated[RunsApi, Depends(get_runs)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
EncoderDep = Annotated[StateEncoder, Depends(get_encoder)]
ClientDep = Annotated[str, Depends(client_name)]
