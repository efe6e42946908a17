"""``/viser/``: the HTTP and websocket proxy to the loopback viser server.

Browsers never reach viser directly (it binds 127.0.0.1 on a port of its own); they load
its client from ``/viser/`` and the client opens its websocket at its own page URL
(``/viser``), both through FastAPI, so the access token guards the 3D view and its clicks
like every other route. The websocket subprotocol ``viser-v<version>`` is passed through
unchanged: viser refuses a client without it. The token check is injected (the app passes
``server.security``'s), which keeps this module free of the settings.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable

import httpx
import websockets
from fastapi import APIRouter, HTTPException, Request, WebSocket
from fastapi.responses import RedirectResponse, Response
from starlette.requests import HTTPConnection
from starlette.websockets import WebSocketDisconnect
from websockets.asyncio.client import ClientConnection, connect

log = logging.getLogger(__name__)

TokenCheck = Callable[[HTTPConnection], bool]
POLICY_VIOLATION = 1008  # websocket close code: the token was missing or wrong
_PASSED_HEADERS = ("content-type", "content-encoding", "content-length", "cache-control")


def viser_port(conn: HTTPConnection) -> int | None:
    """The port of the running viser server, None when the 3D view is off."""
    scene = getattr(conn.app.state, "scene", None)
    return None if scene is None else int(scene.port)


def build_router(token_ok: TokenCheck) -> APIRouter:
    """Routes ``GET /viser``, ``GET /viser/{path}`` and websocket ``/viser``."""
    router = APIRouter(include_in_schema=False)

    @router.get("/viser")
    async def viser_root(request: Request) -> RedirectResponse:
        """The client must load from ``/viser/`` so its websocket URL is ``/viser``."""
        query = f"?{request.url.query}" if request.url.query else ""
        return RedirectResponse(f"/viser/{query}", status_code=307)

    @router.get("/viser/{path:path}")
    async def viser_http(path: str, request: Request) -> Response:
        """The viser client's files, fetched from the loopback server as they are."""
        if not token_ok(request):
            raise HTTPException(401, "missing or wrong access token")
        port = viser_port(request)
        if port is None:
            raise HTTPException(503, "the 3D view is not running (view3d is off)")
        return await _fetch(port, path, request)

    @router.websocket("/viser")
    async def viser_ws(websocket: WebSocket) -> None:
        """Pump frames both ways between the browser and viser, until either side closes."""
        if not token_ok(websocket):
            await websocket.close(code=POLICY_VIOLATION, reason="missing or wrong access token")
            return
        port = viser_port(websocket)
        if port is None:
            await websocket.close(code=1013, reason="the 3D view is not running")
            return
        await _bridge(websocket, port)

    return router


async def _fetch(port: int, path: str, request: Request) -> Response:
    # httpx would ask for gzip on its own; ask only for what the browser accepts.
    headers = {"accept-encoding": request.headers.get("accept-encoding", "identity")}
    url = f"http://127.0.0.1:{port}/{path}"
    try:
        async with (
            httpx.AsyncClient(timeout=10.0) as client,
            client.stream("GET", url, headers=headers) as upstream,
        ):
            # Raw bytes: a gzip body stays gzip, with its Content-Encoding passed on.
            body = b"".join([chunk async for chunk in upstream.aiter_raw()])
    except httpx.HTTPError as exc:
        raise HTTPException(502, f"viser did not answer: {exc}") from exc
    passed = {k: v for k, v in upstream.headers.items() if k.lower() in _PASSED_HEADERS}
    passed["content-length"] = str(len(body))
    return Response(body, status_code=upstream.status_code, headers=passed)


async def _bridge(websocket: WebSocket, port: int) -> None:
    offered = list(websocket.scope.get("subprotocols", []))
    try:
        upstream = await connect(
            f"ws://127.0.0.1:{port}/",
            subprotocols=[websockets.Subprotocol(p) for p in offered] or None,
            max_size=None,
            compression=None,
            open_timeout=10.0,
        )
    except (OSError, websockets.WebSocketException) as exc:
        log.warning("viser websocket unavailable: %s", exc)
        await websocket.close(code=1011, reason="viser unavailable")
        return
    async with upstream:
        await websocket.accept(subprotocol=upstream.subprotocol)
        tasks = {
            asyncio.create_task(_browser_to_viser(websocket, upstream)),
            asyncio.create_task(_viser_to_browser(upstream, websocket)),
        }
        _, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for task in pending:
            task.cancel()
        for task in pending:
            with contextlib.suppress(asyncio.CancelledError):
                await task
    with contextlib.suppress(RuntimeError, WebSocketDisconnect):  # the browser left first
        await websocket.close()


async def _browser_to_viser(websocket: WebSocket, upstream: ClientConnection) -> None:
    try:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            data = message.get("bytes")
            await upstream.send(data if data is not None else message.get("text", ""))
    except (WebSocketDisconnect, websockets.ConnectionClosed):
        return


async def _viser_to_browser(upstream: ClientConnection, websocket: WebSocket) -> None:
    try:
        async for frame in upstream:
            if isinstance(frame, bytes):
                await websocket.send_bytes(frame)
            else:
                await websocket.send_text(frame)
    except (WebSocketDisconnect, websockets.ConnectionClosed, RuntimeError):
        return
