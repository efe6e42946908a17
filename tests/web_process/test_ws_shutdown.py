"""A console stopping while a page closes its websocket: the server's protocol answers the
page's close, and a shutdown in that window must not send a second one (uvicorn 0.58 did,
websockets raised InvalidState, and the exception ended the server's thread mid-stop)."""

from __future__ import annotations

import asyncio
from typing import Any

import uvicorn
from uvicorn.server import ServerState
from websockets.client import ClientProtocol
from websockets.frames import Opcode
from websockets.uri import parse_uri

from server.web_process.framed_ws import ConsoleWebSocket


async def _echo_until_closed(scope: Any, receive: Any, send: Any) -> None:
    assert scope["type"] == "websocket"
    assert (await receive())["type"] == "websocket.connect"
    await send({"type": "websocket.accept"})
    while (await receive())["type"] != "websocket.disconnect":
        pass


class _Transport(asyncio.Transport):
    """What the protocol writes, and whether it closed the connection (a socket's close
    completes later: the connection stays in the server's set until then)."""

    def __init__(self) -> None:
        super().__init__()
        self.written = bytearray()
        self.closed = False

    def get_extra_info(self, name: str, default: Any = None) -> Any:
        return {"sockname": ("127.0.0.1", 8000), "peername": ("127.0.0.1", 50000)}.get(
            name, default
        )

    def write(self, data: bytes | bytearray | memoryview) -> None:
        self.written += data

    def close(self) -> None:
        self.closed = True

    def is_closing(self) -> bool:
        return self.closed


def test_a_shutdown_after_the_peer_began_closing_sends_no_second_close() -> None:
    async def scenario() -> _Transport:
        config = uvicorn.Config(_echo_until_closed, ws=ConsoleWebSocket, lifespan="off")
        config.load()
        server = ConsoleWebSocket(config, ServerState(), {})
        transport = _Transport()
        server.connection_made(transport)
        page = ClientProtocol(parse_uri("ws://127.0.0.1:8000/ws"))
        page.send_request(page.connect())
        server.data_received(b"".join(page.data_to_send()))
        async with asyncio.timeout(5.0):
            while not server.handshake_complete:
                await asyncio.sleep(0.005)
        page.receive_data(bytes(transport.written))
        transport.written.clear()
        page.send_close(1001, "the page is closing")
        server.data_received(b"".join(page.data_to_send()))
        assert transport.closed  # the server answered the close and is closing
        server.shutdown()  # the console stops now: no exception, nothing more sent
        page.receive_data(bytes(transport.written))
        closes = [f for f in page.events_received() if getattr(f, "opcode", None) is Opcode.CLOSE]
        assert len(closes) == 1  # the answer to the page's close, and nothing after it
        return transport

    transport = asyncio.run(scenario())
    assert transport.closed
