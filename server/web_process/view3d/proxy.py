"""``/viser/``: the HTTP and websocket proxy to viser's private Unix socket.

Browsers never reach viser directly (it listens on a 0600 Unix socket,
``server.web_process.view3d.uds``,
and on no TCP port); they load its client from ``/viser/`` and the client opens its
websocket at its own page URL (``/viser``), both through FastAPI, so the Host, Origin and
token checks guard the 3D view and its clicks like every other route. The websocket
subprotocol ``viser-v<version>`` is passed through unchanged: viser refuses a client
without it. Each bridged websocket names its browser's operator to viser in a header
(clicks are logged with it) and is logged itself, with the browser's address. The token
check is injected (the app passes ``server.web_process.security.tokens``'s).

A page loads its view from ``/viser/v/<view key>/`` (a random key of its own), so the
client's websocket opens at ``/viser/v/<view key>`` and the proxy names that key to viser
too (``viser_uds.VIEW_HEADER``): ``PUT /api/view/<key>`` can then find that page's viewer,
e.g. to lower its rate while the tab is hidden. The key only routes; it grants nothing.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re
from collections.abc import Callable

import httpx
import websockets
from fastapi import APIRouter, HTTPException, Request, WebSocket
from fastapi.responses import RedirectResponse, Response
from starlette.requests import HTTPConnection
from starlette.websockets import WebSocketDisconnect
from websockets.asyncio.client import ClientConnection, unix_connect

from server.web_process import identity
from server.web_process.view3d import uds as viser_uds

log = logging.getLogger(__name__)

TokenCheck = Callable[[HTTPConnection], bool]
POLICY_VIOLATION = 1008  # websocket close code: the token was missing or wrong
_PASSED_HEADERS = ("content-type", "content-encoding", "content-length", "cache-control")
_VIEW_KEY = "[A-Za-z0-9_-]{8,64}"  # a page's view key (web/js/view3d.js draws it)
VIEW_KEY_PATTERN = f"^{_VIEW_KEY}$"
_KEYED_PATH = re.compile(f"^v/({_VIEW_KEY})/(.*)$", re.DOTALL)


def viser_socket(conn: HTTPConnection) -> str | None:
    """The Unix socket of the running viser server, None when the 3D view is off."""
    scene = getattr(conn.app.state, "scene", None)
    return None if scene is None else str(scene.socket_path)


def _who(conn: HTTPConnection) -> str:
    return identity.identity(conn, int(conn.app.state.settings.port))


def _peer(conn: HTTPConnection) -> str:
    return f"{conn.client.host}:{conn.client.port}" if conn.client else "unknown"


def build_router(token_ok: TokenCheck) -> APIRouter:
    """Routes ``GET /viser`` and ``/viser/{path}``, websockets ``/viser`` and ``/viser/v/{key}``."""
    router = APIRouter(include_in_schema=False)

    @router.get("/viser")
    async def viser_root(request: Request) -> RedirectResponse:
        """The client must load from ``/viser/`` so its websocket URL is ``/viser``."""
        query = f"?{request.url.query}" if request.url.query else ""
        return RedirectResponse(f"/viser/{query}", status_code=307)

    @router.get("/viser/{path:path}")
    async def viser_http(path: str, request: Request) -> Response:
        """The viser client's files, fetched from the loopback server as they are (under a
        page's ``v/<view key>/`` too: the client loads its files relative to its page)."""
        if not token_ok(request):
            raise HTTPException(401, "missing or wrong access token")
        sock = viser_socket(request)
        if sock is None:
            raise HTTPException(503, "the 3D view is not running (view3d is off)")
        keyed = _KEYED_PATH.match(path)
        return await _fetch(sock, keyed.group(2) if keyed else path, request)

    @router.websocket("/viser")
    async def viser_ws(websocket: WebSocket) -> None:
        """Pump frames both ways between the browser and viser, until either side closes."""
        await _serve_ws(websocket, None)

    @router.websocket("/viser/v/{view_key}")
    async def viser_ws_keyed(websocket: WebSocket, view_key: str) -> None:
        """The same, for a page's own view key (``PUT /api/view/{key}`` finds its viewer)."""
        if re.fullmatch(VIEW_KEY_PATTERN, view_key) is None:
            await websocket.close(code=POLICY_VIOLATION, reason="bad view key")
            return
        await _serve_ws(websocket, view_key)

    async def _serve_ws(websocket: WebSocket, view_key: str | None) -> None:
        if not token_ok(websocket):
            await websocket.close(code=POLICY_VIOLATION, reason="missing or wrong access token")
            return
        sock = viser_socket(websocket)
        if sock is None:
            await websocket.close(code=1013, reason="the 3D view is not running")
            return
        bus = websocket.app.state.stage.bus
        who, peer = _who(websocket), _peer(websocket)
        bus.publish("viser_open", f"{who}#viser", client=peer)
        try:
            await _bridge(websocket, sock, who, view_key)
        finally:
            bus.publish("viser_close", f"{who}#viser", client=peer)

    return router


async def _fetch(sock: str, path: str, request: Request) -> Response:
    # httpx would ask for gzip on its own; ask only for what the browser accepts.
    headers = {"accept-encoding": request.headers.get("accept-encoding", "identity")}
    url = f"http://viser/{path}"
    transport = httpx.AsyncHTTPTransport(uds=sock)
    try:
        async with (
            httpx.AsyncClient(transport=transport, timeout=10.0) as client,
            client.stream("GET", url, headers=headers) as upstream,
        ):
            # Raw bytes: a gzip body stays gzip, with its Content-Encoding passed on.
            body = b"".join([chunk async for chunk in upstream.aiter_raw()])
    except httpx.HTTPError as exc:
        raise HTTPException(502, f"viser did not answer: {exc}") from exc
    passed = {k: v for k, v in upstream.headers.items() if k.lower() in _PASSED_HEADERS}
    passed["content-length"] = str(len(body))
    return Response(body, status_code=upstream.status_code, headers=passed)


async def _bridge(websocket: WebSocket, sock: str, who: str, view_key: str | None) -> None:
    offered = list(websocket.scope.get("subprotocols", []))
    headers = {viser_uds.CLIENT_HEADER: who}
    if view_key is not None:
        headers[viser_uds.VIEW_HEADER] = view_key
    try:
        upstream = await unix_connect(
            sock,
            "ws://viser/",
            additional_headers=headers,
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
