"""The FastAPI app factory and its lifespan: store, event bus, stage, control loop, stream.

``create_app(settings)`` builds the app; the lifespan starts the parts in dependency
order and stops them in reverse: the run cancelled, the stream stopped, the stage halted
and the loop thread joined, the event log flushed and the database closed.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, RedirectResponse, Response
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match, Mount
from starlette.types import Scope

import server
from server import viser_proxy
from server.api import (
    calibration,
    control,
    controller,
    events,
    motion,
    reach,
    recorder,
    runs,
    state,
    view,
    ws,
)
from server.api.convert import StateEncoder, violation_out
from server.api.docs import install_docs
from server.events import EventBus
from server.limits import BodyLimit, brief_errors
from server.scene import start_scene
from server.security import authorized, ensure_token
from server.security_setup import install_security
from server.settings import VERSION, Settings
from server.stage_link import RemoteRuns, StageLink
from server.stage_service import StageService
from server.stages import LimitError, StageError
from server.store import StorageError, Store

log = logging.getLogger(__name__)

_STAGE_WAIT_S = 15.0  # how long a starting web process waits for the stage process


def web_dir() -> Path | None:
    """The browser page: packaged as ``server/static`` in a wheel, else ``<repo>/web``."""
    for candidate in (
        Path(server.__file__).parent / "static",
        Path(server.__file__).parent.parent / "web",
    ):
        if (candidate / "index.html").is_file():
            return candidate
    return None


@dataclass
class _Parts:
    """What the lifespan started, to stop in reverse."""

    stop: list[Callable[[], None]]


def _embedded(app: FastAPI, settings: Settings, parts: _Parts) -> None:
    """The stage service inside this process: tests and experiments on a virtual clock."""
    service = StageService(settings)
    app.state.store, app.state.bus = service.store, service.bus
    app.state.loop, app.state.runs = service.loop, service.runs
    app.state.processes = lambda: {"stage": service.process_info(), "web": {"pid": os.getpid()}}
    app.state.storage = service.storage_status
    service.start()
    parts.stop.append(service.stop)


def _linked(app: FastAPI, settings: Settings, ipc_dir: Path, parts: _Parts) -> StageLink:
    """The stage process's loop through the link; this process only reads the store."""
    store = Store(settings.data_dir, writer=False)
    bus = EventBus(None)
    link = StageLink(ipc_dir, bus, stream_hz=max(100.0, settings.ws_hz))
    app.state.store, app.state.bus = store, bus
    app.state.loop, app.state.runs = link, RemoteRuns(link)

    def processes() -> dict[str, Any]:
        stage = dict(link.process) if link.down_reason is None else None
        if stage is not None:
            stage["uptime_s"] = time.time() - float(stage["started_s"])
            stage["ticks"] = link.snapshot().tick
        return {"stage": stage, "web": {"pid": os.getpid()}}

    app.state.processes = processes
    app.state.storage = lambda: link.storage  # the stage process writes; it says how that goes
    link.start()
    parts.stop += [store.close, link.stop]
    return link


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    settings: Settings = app.state.settings
    parts = _Parts([])
    if settings.ipc_dir is None:
        _embedded(app, settings, parts)
    else:
        link = _linked(app, settings, settings.ipc_dir, parts)
        if not await asyncio.to_thread(link.wait_ready, _STAGE_WAIT_S):
            log.error("no stage process after %.0f s: %s", _STAGE_WAIT_S, link.down_reason)
    encoder = StateEncoder()
    broadcaster = ws.Broadcaster(app.state.loop, app.state.bus, encoder, settings.ws_hz)
    app.state.state_encoder, app.state.broadcaster = encoder, broadcaster
    stream = asyncio.create_task(broadcaster.run(), name="ws-broadcast")
    app.state.scene = None  # until the 3D view starts: a failed start still shuts down below
    try:
        # --- 3D view: server/scene.py ---
        if settings.view3d and (settings.ipc_dir is None or app.state.loop.down_reason is None):
            app.state.scene = start_scene(app.state.loop, settings)
        # --- end 3D view ---
        yield
    finally:
        # --- 3D view: server/scene.py (stop) ---
        if app.state.scene is not None:
            app.state.scene.stop()
        # --- end 3D view (stop) ---
        stream.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await stream
        for stop in reversed(parts.stop):
            stop()
        log.info("web side shut down")


async def _stage_error(request: Request, exc: Exception) -> JSONResponse:
    """Every refusal of the stage or the loop, mapped to its HTTP status in one place."""
    assert isinstance(exc, StageError)
    violations = exc.violations if isinstance(exc, LimitError) else ()
    body = {
        "detail": str(exc),
        "error": type(exc).__name__,
        "violations": [violation_out(v).model_dump() for v in violations],
    }
    return JSONResponse(body, status_code=exc.status_code)


async def _storage_error(request: Request, exc: Exception) -> JSONResponse:
    """Nothing can be recorded (disk full, read-only): 503, so nothing runs unrecorded."""
    return JSONResponse({"detail": str(exc), "error": "StorageError"}, status_code=503)


async def _invalid(request: Request, exc: Exception) -> JSONResponse:
    """422 with pydantic's reasons: type, location and message only (never the input, so no
    non-finite number a client sent can reach the JSON)."""
    assert isinstance(exc, RequestValidationError)
    errors = brief_errors(list(exc.errors()))
    return JSONResponse({"detail": jsonable_encoder(errors)}, status_code=422)


async def _http_error(request: Request, exc: Exception) -> Response:
    """An API body that cannot even be decoded is invalid input (422) like any other."""
    assert isinstance(exc, StarletteHTTPException)
    if exc.status_code == 400 and request.url.path.startswith("/api/"):
        reason = {"type": "body_unreadable", "loc": ["body"], "msg": str(exc.detail)}
        return JSONResponse({"detail": [reason]}, status_code=422)
    if exc.status_code == 405:  # Starlette names only the first route's methods
        allowed = _allowed_methods(request)
        return JSONResponse({"detail": exc.detail}, 405, headers={"Allow": ", ".join(allowed)})
    return await http_exception_handler(request, exc)


def _allowed_methods(request: Request) -> list[str]:
    """Every method some route of the app serves at this path."""
    methods: set[str] = set()
    for route in request.app.router.routes:
        if isinstance(route, APIRoute) and route.path_regex.fullmatch(request.url.path):
            methods |= route.methods or set()
    return sorted(methods)


class PageMount(Mount):
    """The static page at ``/``, for GET and HEAD outside the API only.

    A plain mount at ``/`` matches every path and method, so an ``OPTIONS /api/move``
    would get the static files' 405 (``Allow: GET, HEAD``) instead of the route's own.
    """

    def matches(self, scope: Scope) -> tuple[Match, Scope]:
        path = scope.get("path", "")
        if scope["type"] != "http" or scope.get("method") not in ("GET", "HEAD"):
            return Match.NONE, {}
        if path.startswith(_API_PREFIXES) or path == "/ws":
            return Match.NONE, {}
        return super().matches(scope)


_API_PREFIXES = ("/api/", "/ws/")


def create_app(settings: Settings | None = None) -> FastAPI:
    """The console's app on the given settings (a token is generated off loopback)."""
    settings = ensure_token(settings if settings is not None else Settings())
    app = FastAPI(
        title="microstage console",
        version=VERSION,
        summary="3-DOF compliant micromotion stage: REST API and state stream",
        lifespan=lifespan,
        docs_url=None,  # served from local assets by install_docs: no CDN needed
        redoc_url=None,
        strict_content_type=True,  # a JSON body must say so: no CSRF by text/plain forms
    )
    app.state.settings = settings
    app.add_exception_handler(StageError, _stage_error)
    app.add_exception_handler(StorageError, _storage_error)  # issue 10: loud, JSON 503
    app.add_exception_handler(RequestValidationError, _invalid)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    routers = (state, motion, runs, ws, controller, recorder, control, events, reach, calibration,
               view)  # fmt: skip
    for module in routers:
        app.include_router(module.router)
    install_docs(app)
    # --- 3D view: server/viser_proxy.py ---
    token, port = settings.token_value(), settings.port
    app.include_router(viser_proxy.build_router(lambda c: authorized(c, token, port)))
    # --- end 3D view proxy ---
    install_security(app, settings)  # server/security_setup.py: Host, Origin, token, logs
    app.add_middleware(BodyLimit)  # outermost: nothing reads an oversized body
    page = web_dir()
    if page is not None:  # after every API route: the static mount catches all paths
        app.router.routes.append(
            PageMount("/", app=StaticFiles(directory=page, html=True), name="web")
        )
    else:

        @app.get("/", include_in_schema=False)
        async def landing() -> RedirectResponse:
            return RedirectResponse("/docs")

    return app
