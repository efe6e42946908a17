"""Dependencies of the routers as named type aliases, read from ``app.state``.

They are ``async`` on purpose: FastAPI runs a plain ``def`` dependency in its thread
pool, which costs more than the whole of a state read.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends
from starlette.requests import HTTPConnection

from server.api.convert import StateEncoder
from server.loop_api import LoopApi, RunsApi
from server.settings import Settings
from server.store import Store

_MAX_CLIENT = 64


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
    """Who asked, for the event log: an ``X-Client`` header if given, else the peer address."""
    named = conn.headers.get("x-client", "").strip()[:_MAX_CLIENT]
    peer = conn.client.host if conn.client else "unknown"
    return f"rest:{named}@{peer}" if named else f"rest:{peer}"


LoopDep = Annotated[LoopApi, Depends(get_loop)]
StoreDep = Annotated[Store, Depends(get_store)]
RunsDep = Annotated[RunsApi, Depends(get_runs)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
EncoderDep = Annotated[StateEncoder, Depends(get_encoder)]
ClientDep = Annotated[str, Depends(client_name)]
