"""viser served on a private Unix socket: the console's one TCP port is the only door.

viser 1.1.1 starts its server in ``viser.infra._infra`` with
``websockets.asyncio.server.serve(handler, host, port, ...)`` (retrying port + 1 on any
``OSError``) and offers no socket option. ``install()`` gives that one module a view of
``websockets`` whose ``serve`` binds a Unix socket when the host is ``unix:<path>``, with
every other keyword (the HTTP handler, the subprotocol choice, the size limit) unchanged;
any other host is passed to the real ``serve``. The socket lives in a fresh 0700
directory and is 0600: no other user can connect, and nothing listens on TCP. The
``/viser/`` proxy connects through it (``socket_path``) after checking the token, Host
and Origin, and names the browser's operator in a header that ``client_identity`` reads
back for a click, so the event log says who clicked, and the page's view key in another
(``client_view_key``), so the page can lower its own view's rate while its tab is hidden.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import socket
import stat
import tempfile
import threading
from pathlib import Path
from types import ModuleType, TracebackType
from typing import Any

import websockets
import websockets.asyncio.server as ws_server

UNIX_PREFIX = "unix:"
CLIENT_HEADER = "x-microstage-client"  # set by the proxy: whose browser this connection is
VIEW_HEADER = "x-microstage-view"  # set by the proxy: which page's 3D view (its view key)
SOCKET_NAME = "viser.sock"
_MAX_PATH = 100  # sun_path holds 108 bytes on Linux
_install_lock = threading.Lock()


def private_socket_path() -> Path:
    """A socket path in a new directory only this user can enter."""
    directory = Path(tempfile.mkdtemp(prefix="microstage-viser-"))  # mode 0700
    path = directory / SOCKET_NAME
    if len(os.fsencode(path)) > _MAX_PATH:
        raise OSError(f"socket path too long for AF_UNIX: {path}")
    return path


def probe_bind(path: Path) -> None:
    """Bind and release ``path`` once: viser would retry a failing bind silently forever."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.bind(os.fspath(path))
    path.unlink()


def host_for(path: Path) -> str:
    """The ``host`` to give ``viser.ViserServer`` so that it serves on ``path``."""
    return f"{UNIX_PREFIX}{os.fspath(path)}"


class _UnixServe:
    """``async with`` like websockets' ``serve``, on a Unix socket removed on exit."""

    def __init__(self, handler: Any, path: str, kwargs: dict[str, Any]) -> None:
        self._path = Path(path)
        self._serve = ws_server.serve(handler, unix=True, path=path, **kwargs)

    async def __aenter__(self) -> ws_server.Server:
        with contextlib.suppress(FileNotFoundError):
            if stat.S_ISSOCK(self._path.lstat().st_mode):  # a stale one from a crash
                self._path.unlink()
        server = await self._serve.__aenter__()
        self._path.chmod(0o600)
        return server

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        try:
            await self._serve.__aexit__(exc_type, exc, tb)
        finally:
            with contextlib.suppress(OSError):
                self._path.unlink()
            with contextlib.suppress(OSError):  # only when empty: ours, made by mkdtemp
                self._path.parent.rmdir()


def _serve(handler: Any, host: Any = None, port: Any = None, **kwargs: Any) -> Any:
    if isinstance(host, str) and host.startswith(UNIX_PREFIX):
        return _UnixServe(handler, host[len(UNIX_PREFIX) :], kwargs)
    return ws_server.serve(handler, host, port, **kwargs)


class _Facade:
    """A module seen through: named attributes replaced, everything else the original's."""

    def __init__(self, real: ModuleType, **replaced: Any) -> None:
        self._real = real
        self.__dict__.update(replaced)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)


def install() -> None:
    """Let viser's own server module bind ``unix:<path>`` hosts (idempotent)."""
    infra = importlib.import_module("viser.infra._infra")
    with _install_lock:
        if isinstance(getattr(infra, "websockets", None), _Facade):
            return
        server = _Facade(ws_server, serve=_serve)
        aio = _Facade(websockets.asyncio, server=server)
        setattr(infra, "websockets", _Facade(websockets, asyncio=aio))  # noqa: B010


def client_identity(viser_server: Any, client_id: int) -> str | None:
    """Who the proxy said a viser client is (its ``X-Microstage-Client``), None if unknown."""
    return _client_header(viser_server, client_id, CLIENT_HEADER)


def client_view_key(viser_server: Any, client_id: int) -> str | None:
    """The page a viser client belongs to (its ``X-Microstage-View``), None if unknown."""
    return _client_header(viser_server, client_id, VIEW_HEADER)


def _client_header(viser_server: Any, client_id: int, name: str) -> str | None:
    live = getattr(getattr(viser_server, "_websock_server", None), "_live_connections", {})
    connection = live.get(client_id)
    if connection is None or connection.request is None:
        return None
    value = connection.request.headers.get(name)
    return None if value is None else str(value)
