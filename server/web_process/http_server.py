"""The console's uvicorn server: ``server.web_process.security.limits``' limits, and a stop the
page sees first.

When uvicorn stops it closes every connection at once, the page's ``/ws`` stream and its
3D view's websocket alike. Both close events then reach the page's one main thread
together, and viser's client, handling its own, can hold that thread for seconds on a
software-rendered browser (measured: the page turned grey 1.9–2.0 s after the server had
stopped with the view shown, 0.1 s before it had with the view hidden). So each stream is
first sent a ``bye`` message and closed with 1001 "going away", and every other socket a
moment later: the page greys its badges and drops its 3D view before viser's client gets
to work. A killed process still closes both at once: the page's own 0.8 s silence check
is all there is then.
"""

from __future__ import annotations

import asyncio
import gc
import json
import logging
import socket

import uvicorn
from fastapi import FastAPI

from server.web_process.security.connections import connection_limit
from server.web_process.security.limits import uvicorn_limits

log = logging.getLogger(__name__)

STREAM_FIRST_S = 0.5  # the page's bye handler and a repaint (a SwiftShader frame can take 0.3 s)
GOING_AWAY = 1001


BYE = json.dumps({"type": "bye", "data": {"reason": "the console is stopping"}})


async def close_streams(app: FastAPI) -> int:
    """Tell every ``/ws`` client the console stops, close it with 1001 and give the pages a
    moment; how many. The message, not the close, is what a page acts on at once: a
    browser reports a close only once the closing handshake and the TCP close are done."""
    scene = getattr(app.state, "scene", None)
    if scene is not None:  # no new 3D frame to draw keeps the pages' threads free for the bye
        scene.stop_frames()
    broadcaster = getattr(app.state, "broadcaster", None)
    if broadcaster is None:
        return 0
    clients = broadcaster.stop_streams(BYE, GOING_AWAY, "the console is stopping")
    if clients:
        waits = [asyncio.create_task(c.finished.wait()) for c in clients]
        _, pending = await asyncio.wait(waits, timeout=STREAM_FIRST_S)
        for wait in pending:  # a client that cannot take its bye is closed with the rest
            wait.cancel()
        await asyncio.sleep(STREAM_FIRST_S)
    return len(clients)


class ConsoleServer(uvicorn.Server):
    """uvicorn, stopping the state streams before every other connection. With
    ``freeze_gc``, what exists once the app has started (the modules, the app, the 3D
    scene: hundreds of thousands of objects) is moved out of the collector's generations,
    so a full collection under load walks only what came after, not all of it (measured
    in ``docs/performance.md``: the pings' tail)."""

    def __init__(self, config: uvicorn.Config, app: FastAPI, freeze_gc: bool = False) -> None:
        super().__init__(config)
        self._console_app = app
        self._freeze_gc = freeze_gc

    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        await super().startup(sockets)
        if self._freeze_gc and not self.should_exit:
            gc.collect()
            gc.freeze()

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        try:
            closed = await close_streams(self._console_app)
        except Exception:  # stopping must go on whatever the streams do
            log.exception("closing the state streams first failed")
        else:
            log.info("closed %d state stream(s) before the other connections", closed)
        await super().shutdown(sockets)


def console_server(
    app: FastAPI,
    host: str,
    port: int,
    log_level: str = "info",
    max_connections: int | None = None,
    freeze_gc: bool = False,
) -> ConsoleServer:
    """The server ``microstage serve`` and the tests run ``app`` on (``max_connections``: at
    most this many open at once; by default what the process's descriptors allow;
    ``freeze_gc``: for a process of its own, see ``ConsoleServer``)."""
    config = uvicorn.Config(
        app, host=host, port=port, log_level=log_level, lifespan="on", **uvicorn_limits()
    )
    limit = connection_limit() if max_connections is None else max_connections
    config.max_connections = limit  # type: ignore[attr-defined]  # read by ConsoleH11
    return ConsoleServer(config, app, freeze_gc)
