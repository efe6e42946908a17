"""Access control: a token guards every HTTP and websocket request when one is required.

Bound to loopback without a token, the console is open to this machine only. Bound to any
other address it requires a token (one is generated and printed, as Jupyter does, when
none is configured). A request carries it as ``Authorization: Bearer <token>``, as a
``?token=`` query, or in the cookie set when a browser first opens ``/?token=...``; so
the page, its websocket and the proxied 3D view (``/viser/``) are all covered by the one
ASGI middleware below. ``authorized`` is the same check for code that needs it directly.
"""

from __future__ import annotations

import hmac
import logging
import secrets
from http.cookies import SimpleCookie

from pydantic import SecretStr
from starlette.datastructures import MutableHeaders
from starlette.requests import HTTPConnection
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from server.settings import Settings

log = logging.getLogger(__name__)

COOKIE_NAME = "microstage_token"
QUERY_NAME = "token"


def ensure_token(settings: Settings) -> Settings:
    """Settings with a generated token when the bind address is not loopback and none is set."""
    if settings.token is not None or settings.loopback:
        return settings
    generated = SecretStr(secrets.token_urlsafe(24))
    return settings.model_copy(update={"token": generated})


def presented_token(conn: HTTPConnection) -> tuple[str | None, bool]:
    """The token a request carries, and whether it came in the query string."""
    auth = conn.headers.get("authorization", "")
    scheme, _, value = auth.partition(" ")
    if scheme.lower() == "bearer" and value:
        return value.strip(), False
    if QUERY_NAME in conn.query_params:
        return conn.query_params[QUERY_NAME], True
    return conn.cookies.get(COOKIE_NAME), False


def authorized(conn: HTTPConnection, token: str | None) -> bool:
    """True when no token is required or the request presents the right one."""
    if token is None:
        return True
    presented, _ = presented_token(conn)
    return presented is not None and hmac.compare_digest(presented.encode(), token.encode())


def url_with_token(settings: Settings) -> str:
    """The address to open in a browser, with the token when one is required."""
    host = settings.host
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    if ":" in shown:
        shown = f"[{shown}]"
    url = f"http://{shown}:{settings.port}/"
    token = settings.token_value()
    return f"{url}?{QUERY_NAME}={token}" if token else url


class TokenMiddleware:
    """Refuses HTTP (401) and websocket (close 1008) requests without the token."""

    def __init__(self, app: ASGIApp, token: str | None) -> None:
        self.app = app
        self.token = token

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket") or self.token is None:
            await self.app(scope, receive, send)
            return
        conn = HTTPConnection(scope)
        if not authorized(conn, self.token):
            await self._refuse(scope, receive, send)
            return
        _, via_query = presented_token(conn)
        if via_query and scope["type"] == "http":
            send = self._setting_cookie(send)
        await self.app(scope, receive, send)

    async def _refuse(self, scope: Scope, receive: Receive, send: Send) -> None:
        client = scope.get("client")
        log.warning("refused %s %s from %s: no valid token", scope["type"], scope["path"], client)
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008, "reason": "token required"})
            return
        response = JSONResponse(
            {"detail": "a valid access token is required", "error": "Unauthorized"},
            status_code=401,
            headers={"WWW-Authenticate": "Bearer"},
        )
        await response(scope, receive, send)

    def _setting_cookie(self, send: Send) -> Send:
        """Remember a token given in the URL, so the page's later requests carry it."""
        cookie: SimpleCookie = SimpleCookie()
        cookie[COOKIE_NAME] = self.token or ""
        morsel = cookie[COOKIE_NAME]
        morsel["path"] = "/"
        morsel["httponly"] = True
        morsel["samesite"] = "Strict"

        async def wrapped(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                headers.append("set-cookie", morsel.OutputString())
            await send(message)

        return wrapped
