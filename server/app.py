"""The FastAPI app factory and its lifespan: store, event bus, stage, control loop, stream.

``create_app(settings)`` builds the app; the lifespan starts the parts in dependency
order and stops them in reverse: the run cancelled, the stream stopped, the stage halted
and the loop thread joined, the event log flushed and the database closed.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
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
from server.api import events, motion, reach, runs, state, ws
from server.api.convert import StateEncoder, violation_out
from server.api.docs import install_docs
from server.events import EventBus
from server.loop import ControlLoop
from server.runs import RunManager
from server.scene import start_scene
from server.security import TokenMiddleware, authorized, ensure_token
from server.settings import VERSION, Settings
from server.stages import LimitError, StageError, make_stage
from server.store import Store
from sim.controller import Controller, ControllerConfig
from sim.linear import LinearKinematics

log = logging.getLogger(__name__)

# The loop thread must get the GIL back within a fraction of its 1 ms period; Python's
# default switch interval (5 ms) would let a busy request handler hold it far longer.
_SWITCH_INTERVAL_S = 0.0005
_EVENT_LOOP_NICE = -10


def web_dir() -> Path | None:
    """The browser page: packaged as ``server/static`` in a wheel, else ``<repo>/web``."""
    for candidate in (
        Path(server.__file__).parent / "static",
        Path(server.__file__).parent.parent / "web",
    ):
        if (candidate / "index.html").is_file():
            return candidate
    return None


def build_loop(settings: Settings, bus: EventBus) -> ControlLoop:
    """The stage backend and the controller around it, joined by a control loop."""
    stage = make_stage(settings)
    config = ControllerConfig(stroke=stage.info.stroke, rate_hz=settings.loop_hz)
    controller = Controller(config)
    kinematics = LinearKinematics(config.jacobian)
    return ControlLoop(
        stage,
        controller,
        kinematics,
        bus,
        rate_hz=settings.loop_hz,
        clock=settings.clock,
        realtime=settings.realtime,
    )


def _favour_event_loop() -> None:
    """Raise this (the event loop's) thread's priority above ordinary processes.

    The loop thread is SCHED_FIFO, but it must take the interpreter lock from whichever
    thread holds it, usually this one; on a busy machine a holder preempted by other
    processes would keep the loop waiting for milliseconds (priority inversion).
    """
    try:
        os.setpriority(os.PRIO_PROCESS, 0, _EVENT_LOOP_NICE)  # Linux: this thread only
    except (AttributeError, OSError) as exc:
        log.info("event loop keeps its priority (%s)", exc)


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    settings: Settings = app.state.settings
    store = Store(settings.data_dir)
    bus = EventBus(store)
    bus.start()
    loop = build_loop(settings, bus)
    run_manager = RunManager(loop, store, bus)
    encoder = StateEncoder()
    broadcaster = ws.Broadcaster(loop, bus, encoder, settings.ws_hz)
    app.state.store, app.state.bus, app.state.loop = store, bus, loop
    app.state.runs, app.state.state_encoder = run_manager, encoder
    app.state.broadcaster = broadcaster
    previous_switch = sys.getswitchinterval()
    if settings.clock == "wall":
        sys.setswitchinterval(_SWITCH_INTERVAL_S)
    if settings.realtime and settings.clock == "wall":
        _favour_event_loop()
    loop.start()
    stream = asyncio.create_task(broadcaster.run(), name="ws-broadcast")
    bus.publish("server_start", "server", stage=settings.stage, loop_hz=settings.loop_hz)
    app.state.scene = None  # until the 3D view starts: a failed start still shuts down below
    try:
        # --- 3D view: server/scene.py ---
        app.state.scene = start_scene(loop, settings) if settings.view3d else None
        # --- end 3D view ---
        yield
    finally:
        # --- 3D view: server/scene.py (stop) ---
        if app.state.scene is not None:
            app.state.scene.stop()
        # --- end 3D view (stop) ---
        run_manager.stop()
        stream.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await stream
        loop.stop()
        bus.publish("server_stop", "server")
        bus.stop()
        store.close()
        sys.setswitchinterval(previous_switch)
        log.info("shut down: stage halted, loop joined, store closed")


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


def _finite(value: Any) -> Any:
    """JSON cannot carry NaN or infinity: echo such an input back as text."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


async def _invalid(request: Request, exc: Exception) -> JSONResponse:
    """422 with pydantic's reasons, safe for the non-finite numbers it refused."""
    assert isinstance(exc, RequestValidationError)
    return JSONResponse({"detail": _finite(jsonable_encoder(exc.errors()))}, status_code=422)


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
    )
    app.state.settings = settings
    app.add_exception_handler(StageError, _stage_error)
    app.add_exception_handler(RequestValidationError, _invalid)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    for module in (state, motion, runs, ws, events, reach):
        app.include_router(module.router)
    install_docs(app)
    # --- 3D view: server/viser_proxy.py ---
    app.include_router(viser_proxy.build_router(lambda c: authorized(c, settings.token_value())))
    # --- end 3D view proxy ---
    app.add_middleware(TokenMiddleware, token=settings.token_value())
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
