"""The FastAPI app factory and its lifespan: the port to the stage, the store, the stream.

``create_app(settings, stage)`` builds the app on a port to the stage side
(``server.wire.port``); the lifespan starts the parts in dependency order and stops them
in reverse: the 3D view, the websocket stream, the store's read connection, the port.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, RedirectResponse, Response
from fastapi.routing import APIRoute, iter_route_contexts
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match, Mount, compile_path
from starlette.types import Scope

import server
from server.common.errors import LimitError, StageError
from server.common.events import EventBus
from server.common.settings import VERSION, Settings
from server.common.store import StorageError, Store
from server.web_process.api import (
    calibration,
    control,
    controller,
    events,
    motion,
    positions,
    reach,
    recorder,
    runs,
    scans,
    state,
    twin,
    view,
    ws,
)
from server.web_process.api.convert import StateEncoder, violation_out
from server.web_process.api.docs import install_docs
from server.web_process.api.schemas import ErrorOut
from server.web_process.security.admission import Admission
from server.web_process.security.limits import BodyLimit, brief_errors
from server.web_process.security.setup import install_security
from server.web_process.security.tokens import authorized, ensure_token
from server.web_process.view3d import proxy as viser_proxy
from server.web_process.view3d.scene import start_scene
from server.wire.link import StageLink
from server.wire.port import StagePort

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


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    settings: Settings = app.state.settings
    stage: StagePort = app.state.stage
    await stage.start()
    if not await stage.wait_ready(_STAGE_WAIT_S):
        log.error("no stage process after %.0f s: %s", _STAGE_WAIT_S, stage.down_reason)
    if settings.restarted_after is not None:  # pages see that their web side was replaced
        stage.bus.publish("web_restarted", "supervisor",
                          reason=f"the web process {settings.restarted_after}")  # fmt: skip
    # This process only reads the store; the stage side writes it (WAL: both at once).
    app.state.store = await asyncio.to_thread(Store, settings.data_dir, False)
    encoder = StateEncoder()
    broadcaster = ws.Broadcaster(stage, encoder, settings.ws_hz)
    app.state.state_encoder, app.state.broadcaster = encoder, broadcaster
    stream = asyncio.create_task(broadcaster.run(), name="ws-broadcast")
    app.state.scene = None  # until the 3D view starts: a failed start still shuts down below
    try:
        if settings.view3d and stage.down_reason is None:
            app.state.scene = await asyncio.to_thread(start_scene, stage, settings)
        yield
    finally:
        if app.state.scene is not None:
            app.state.scene.stop()
        stream.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await stream
        app.state.store.close()
        await stage.stop()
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


def api_routes(app: FastAPI) -> Iterator[tuple[str, frozenset[str]]]:
    """Every API route of ``app`` as (its full path, its methods), included routers too."""
    for context in iter_route_contexts(app.routes):
        route = context.original_route
        if isinstance(route, APIRoute) and context.path is not None:
            yield context.path, frozenset(route.methods or ())


def _allowed_methods(request: Request) -> list[str]:
    """Every method some route of the app serves at this path."""
    methods: set[str] = set()
    for path, served in api_routes(request.app):
        if compile_path(path)[0].fullmatch(request.url.path):
            methods |= served
    return sorted(methods)


# What any route may answer besides its own: the token (401), the Host and Origin checks
# (403), a body over 64 kB (413), a head over 16 kB (431), and the stage process away or
# the console busy (503). The OpenAPI document lists them (schemathesis holds every answer
# to it); each route adds its own (409, 408, 404, 422).
_ANY: dict[int | str, dict[str, Any]] = {
    status: {"model": ErrorOut, "description": why}
    for status, why in (
        (401, "a valid access token is required (bound beyond loopback)"),
        (403, "the Host or the Origin is not this console's"),
        (413, "the request body is over 64 kB"),
        (431, "the request head is over 16 kB"),
        (503, "the stage process is away, or the console is busy: try again"),
    )
}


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


def create_app(settings: Settings | None = None, stage: StagePort | None = None) -> FastAPI:
    """The console's app on the given settings (a token is generated off loopback), with
    ``stage`` its port to the stage side: by default the stage process whose sockets are
    in ``settings.ipc_dir`` (``server.in_process`` makes one for a stage in this process)."""
    settings = ensure_token(settings if settings is not None else Settings())
    if stage is None:
        if settings.ipc_dir is None:
            raise ValueError("no stage: give an ipc_dir (the stage process's) or a port")
        stage = StageLink(settings.ipc_dir, EventBus(None), stream_hz=max(100.0, settings.ws_hz))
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
    app.state.stage = stage
    app.add_exception_handler(StageError, _stage_error)
    app.add_exception_handler(StorageError, _storage_error)  # loud, JSON 503
    app.add_exception_handler(RequestValidationError, _invalid)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    routers = (state, motion, runs, ws, controller, recorder, control, events, reach, calibration,
               view, positions, scans, twin)  # fmt: skip
    for module in routers:
        app.include_router(module.router, responses=_ANY)
    install_docs(app)
    # --- 3D view: server/web_process/view3d/proxy.py ---
    token, port = settings.token_value(), settings.port
    app.include_router(viser_proxy.build_router(lambda c: authorized(c, token, port)))
    # --- end 3D view proxy ---
    install_security(
        app, settings
    )  # server/web_process/security/setup.py: Host, Origin, token, logs
    app.add_middleware(BodyLimit)  # nothing reads an oversized body
    app.add_middleware(Admission)  # outermost: HALT has a place no other traffic takes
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
