"""Access control: a token guards every HTTP and websocket request when one is required.

Bound to loopback without a token, the console is open to this machine only (the Host and
Origin checks of ``server.web_process.security.origin`` keep other sites' pages out). Bound to
any other
address it requires a token of at least 16 characters; one is generated and printed, as
Jupyter does, when none is configured, and an empty or short one is refused at start-up.
A request carries it as ``Authorization: Bearer <token>``, as a ``?token=`` query, or in
the cookie (named after the port: cookies are not port-scoped) set when a browser first
opens a page with ``?token=...``; that first page is then redirected to its clean URL, so
the token leaves the address bar and the history. The page, its websocket and the proxied
3D view (``/viser/``) are all covered by the one ASGI middleware below.
"""

from __future__ import annotations

import hmac
import logging
import secrets
from http.cookies import SimpleCookie
from urllib.parse import parse_qsl, unquote_plus, urlencode

from pydantic import SecretStr
from starlette.requests import HTTPConnection
from starlette.responses import JSONResponse, RedirectResponse
from starlette.types import ASGIApp, Receive, Scope, Send

from server.common.settings import Settings

log = logging.getLogger(__name__)

COOKIE_PREFIX = "microstage_token_"
QUERY_NAME = "token"
MIN_TOKEN_CHARS = 16


class TokenError(ValueError):
    """A token setting that would leave an exposed console open or guessable."""


def cookie_name(port: int) -> str:
    """The token cookie of the console on ``port``: two consoles on one host keep theirs."""
    return f"{COOKIE_PREFIX}{port}"


def ensure_token(settings: Settings) -> Settings:
    """Settings whose token fits the bind address (raises TokenError when it cannot).

    On loopback an empty token means none. Off loopback a missing token is generated;
    an empty one or one shorter than 16 characters is refused rather than served open.
    """
    token = settings.token_value()
    if settings.loopback:
        return settings.model_copy(update={"token": None}) if token == "" else settings
    if token is None:
        generated = SecretStr(secrets.token_urlsafe(24))
        return settings.model_copy(update={"token": generated})
    if len(token.strip()) < MIN_TOKEN_CHARS:
        raise TokenError(
            f"MICROSTAGE_TOKEN must be at least {MIN_TOKEN_CHARS} characters when bound to "
            f"{settings.host} (got {len(token)}); unset it to have one generated"
        )
    return settings


def presented_token(conn: HTTPConnection, cookie: str) -> tuple[str | None, bool]:
    """The token a request carries, and whether it came in the query string."""
    auth = conn.headers.get("authorization", "")
    scheme, _, value = auth.partition(" ")
    if scheme.lower() == "bearer" and value:
        return value.strip(), False
    query = _query_token(conn.scope.get("query_string", b""))
    if query is not None:
        return query, True
    return conn.cookies.get(cookie), False


def _query_token(raw: bytes) -> str | None:
    """The ``token`` query parameter, named exactly so: a name spelled with percent escapes
    (``tok%65n``) is not a token, whatever a decoder makes of it."""
    for part in raw.split(b"&"):
        name, _, value = part.partition(b"=")
        if name == QUERY_NAME.encode():
            return unquote_plus(value.decode("latin-1"))
    return None


def authorized(conn: HTTPConnection, token: str | None, port: int) -> bool:
    """True when no token is required or the request presents the right one."""
    if token is None:
        return True
    presented, _ = presented_token(conn, cookie_name(port))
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


def clean_location(scope: Scope) -> str:
    """The request's own path and query without ``token``: where a first page redirects.

    Always a path on this server (one leading slash), never another site's address.
    """
    path = "/" + str(scope.get("path", "/")).lstrip("/")
    pairs = parse_qsl(scope.get("query_string", b"").decode("latin-1"), keep_blank_values=True)
    query = urlencode([(k, v) for k, v in pairs if k != QUERY_NAME])
    return f"{path}?{query}" if query else path


class TokenMiddleware:
    """Refuses HTTP (401) and websocket (close 1008) requests without the token."""

    def __init__(self, app: ASGIApp, token: str | None, port: int) -> None:
        self.app = app
        self.token = token
        self.port = port
        self.cookie = cookie_name(port)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket") or self.token is None:
            await self.app(scope, receive, send)
            return
        conn = HTTPConnection(scope)
        if not authorized(conn, self.token, self.port):
            await self._refuse(scope, receive, send)
            return
        _, via_query = presented_token(conn, self.cookie)
        if via_query and _is_page_load(scope):
            await self._redirect_clean(scope, receive, send)
            return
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

    async def _redirect_clean(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Remember a token given in a page's URL in a cookie, and drop it from the URL."""
        cookie: SimpleCookie = SimpleCookie()
        cookie[self.cookie] = self.token or ""
        morsel = cookie[self.cookie]
        morsel["path"] = "/"
        morsel["httponly"] = True
        morsel["samesite"] = "Strict"
        response = RedirectResponse(clean_location(scope), status_code=303)
        response.headers.append("set-cookie", morsel.OutputString())
        response.headers["cache-control"] = "no-store"
        await response(scope, receive, send)


def _is_page_load(scope: Scope) -> bool:
    """A browser opening a page (not a script reading the API): worth a clean URL."""
    if scope["type"] != "http" or scope.get("method") not in ("GET", "HEAD"):
        return False
    path = str(scope.get("path", ""))
    return not (path.startswith("/api/") or path == "/openapi.json")
