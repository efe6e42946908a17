"""The console's websocket protocol: uvicorn's sans-I/O one, plus a way to write a frame
that was encoded once for every client.

A server's frames are not masked, so the bytes of a text frame are the same for every
client. Through ASGI each ``send_text`` costs a task wakeup, a timeout, a re-encode of the
string and a frame built by the websocket library, for every client and every message.
``FrameWriter``, found in the scope's ``extensions`` under ``EXTENSION``, takes the finished
bytes instead: the ``/ws`` broadcaster writes one frame to all its clients in one pass.
Anything else (the handshake, pings, the close) stays with uvicorn and its protocol.

The frames written here are never compressed (RSV1 clear), and the console's server
negotiates no permessage-deflate (``server.web_process.security.limits``): compressing per
client would undo the point (every client's deflate context differs), and Chromium, with
deflate negotiated, lost the page's halt event among uncompressed frames (the browser test
``tests/web/test_console_badges.py``), although the extension allows them.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol
from websockets.frames import Frame, Opcode
from websockets.protocol import State

EXTENSION = "microstage.frames"


def text_frame(text: str) -> bytes:
    """One whole, unmasked, uncompressed text frame: what a server sends for ``text``."""
    return Frame(Opcode.TEXT, text.encode()).serialize(mask=False)


class FrameWriter:
    """Pre-encoded frames onto one websocket's transport, in the order they are written."""

    def __init__(self, protocol: ConsoleWebSocket) -> None:
        self._protocol = protocol

    def open(self) -> bool:
        """The handshake is done and no close has been sent or received. The protocol's
        state, not the transport's, says so: a peer's close is answered with a close that
        shuts the transport's write side (a lingering close, ``server.web_process.security.
        connections``) while the transport itself is not closing yet."""
        p = self._protocol
        return p.handshake_complete and not p.close_sent and p.conn.state is State.OPEN

    def can_write(self) -> bool:
        """Open and under the transport's high-water mark: a frame written now is taken by
        the kernel or a short buffer, not piled up behind a peer that does not read."""
        return self.open() and self._protocol.writable.is_set()

    async def writable(self) -> None:
        """Until the transport drains below its low-water mark (or the peer leaves)."""
        await self._protocol.writable.wait()

    def write(self, frame: bytes) -> bool:
        """Write one frame from ``text_frame``; False (and nothing written) once closed."""
        if not self.open():
            return False
        self._protocol.transport.write(frame)
        return True


class ConsoleWebSocket(WebSocketsSansIOProtocol):
    """uvicorn's websocket protocol, offering a ``FrameWriter`` to the app."""

    async def run_asgi(self) -> None:
        # The scope exists from the handshake on, and the app reads it only from here. An
        # extension's value is a dict (ASGI), so the writer is one of its entries.
        self.scope.setdefault("extensions", {})[EXTENSION] = {"writer": FrameWriter(self)}
        await super().run_asgi()

    def shutdown(self) -> None:
        # uvicorn answers a close the peer began without marking a close as sent; a server
        # stopping in that window sent a second close, which websockets refuses
        # (InvalidState), and the exception ended the server's thread mid-shutdown. The
        # closing handshake is done then: only the transport is left to close.
        if self.handshake_complete and not self.close_sent and self.conn.state is not State.OPEN:
            self.close_sent = True
            self.stop_keepalive()
            self.transport.close()
            return
        super().shutdown()


def frame_writer(scope: Mapping[str, Any]) -> FrameWriter | None:
    """The connection's ``FrameWriter``, or None under a server without one (a test client)."""
    writer = (scope.get("extensions") or {}).get(EXTENSION, {}).get("writer")
    return writer if isinstance(writer, FrameWriter) else None
