"""Where a request comes from: the Host allowlist, Origin checks, and the security headers.

Jupyter Server's defences for a local web app, as one pure ASGI middleware:

- **Host allowlist** (DNS rebinding): a page on ``evil.example`` whose name later resolves
  to 127.0.0.1 sends ``Host: evil.example``; only loopback names, the bind address, IP
  literals on a wildcard bind (a rebinding page cannot put a bare IP in Host) and names
  given with ``--allowed-host`` are served. Anything else is a 403 before any route runs.
- **Origin** (CSRF, cross-site websockets): every request with a method other than GET or
  HEAD, every websocket and every GET that costs the stage real work (``COSTLY_GETS``) is
  refused when its ``Origin`` is not the console's own (or
  is ``null``), or when ``Sec-Fetch-Site`` says another site or port sent it. A request
  with neither header (curl, httpx, the examples) is not from a browser page and passes.
- **Headers**: CSP ``frame-ancestors 'self'`` (no other site may frame the console),
  ``nosniff``, and no referrer leaving for another origin.
"""

from __future__ import annotations

import ipaddress
import logging
import re
import socket
from collections.abc import Iterable
from urllib.parse import urlsplit

from starlette.datastructures import Headers, MutableHeaders
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

log = logging.getLogger(__name__)

LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1", "localhost.localdomain"})
SAFE_METHODS = frozenset({"GET", "HEAD"})
# Sec-Fetch-Site values a browser gives a request the console's own page sent ("none":
# typed into the address bar). "same-site" is another port of this host: refused.
_OWN_FETCH_SITES = frozenset({"same-origin", "none"})
SECURITY_HEADERS = (
    ("content-security-policy", "frame-ancestors 'self'"),
    ("x-content-type-options", "nosniff"),
    ("referrer-policy", "same-origin"),
)
WILDCARD_HOSTS = frozenset({"0.0.0.0", "::", ""})


def split_host(host_header: str) -> str:
    """The name in a Host header, lower case, without port or IPv6 brackets."""
    host = host_header.strip().lower()
    if host.startswith("["):
        return host[1:].partition("]")[0]
    if host.count(":") == 1:  # name:port; a bare IPv6 literal has several colons
        return host.partition(":")[0]
    return host


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
    except ValueError:
        return False
    return True


class HostPolicy:
    """Which Host names the console answers to (see the module docstring)."""

    def __init__(self, bind_host: str, allowed_hosts: Iterable[str] = ()) -> None:
        names = set(LOOPBACK_NAMES) | {split_host(h) for h in allowed_hosts if h.strip()}
        self.wildcard = bind_host in WILDCARD_HOSTS
        if self.wildcard:  # reachable under this machine's own names too
            names |= {socket.gethostname().lower(), socket.getfqdn().lower()}
        else:
            names.add(split_host(bind_host))
        self.names = frozenset(names)

    def allows(self, host_header: str | None) -> bool:
        if not host_header:
            return False  # HTTP/1.1 requires Host; without one there is nothing to check
        name = split_host(host_header)
        if name in self.names or name.endswith(".localhost"):
            return True
        if _is_ip(name):
            return self.wildcard or ipaddress.ip_address(name).is_loopback
        return False


def same_origin(origin: str, scheme: str, host_header: str) -> bool:
    """True when ``origin`` is the origin the request was addressed to (scheme, host, port)."""
    parts = urlsplit(origin)
    if parts.scheme not in ("http", "https") or not parts.netloc:
        return False  # "null", file://, chrome-extension:// ...
    web_scheme = {"ws": "http", "wss": "https"}.get(scheme, scheme)
    default = {"http": 80, "https": 443}
    req = urlsplit(f"{web_scheme}://{host_header}")
    try:
        return (
            parts.scheme == web_scheme
            and (parts.hostname or "") == (req.hostname or "")
            and (parts.port or default[parts.scheme]) == (req.port or default[web_scheme])
        )
    except ValueError:  # a port that is not a number
        return False


def cross_origin_reason(scope: Scope) -> str | None:
    """Why a state-changing request or a websocket is refused as cross-origin, else None."""
    headers = Headers(scope=scope)
    fetch_site = headers.get("sec-fetch-site")
    if fetch_site is not None and fetch_site.lower() not in _OWN_FETCH_SITES:
        return f"Sec-Fetch-Site: {fetch_site}"
    origin = headers.get("origin")
    if origin is None:
        return None  # not sent by a browser page: a script, which the token (if any) guards
    if not same_origin(origin, scope.get("scheme", "http"), headers.get("host", "")):
        return f"Origin {origin!r} is not this console's"
    return None


def _in_process(scope: Scope) -> bool:
    """Starlette's TestClient (Host ``testserver``): a caller inside this process, no socket.

    Over a socket the ASGI server sets ``client`` to the peer's address, never this name.
    """
    client, server = scope.get("client") or ("",), scope.get("server") or ("",)
    return bool(client[0] == "testclient" and server[0] == "testserver")


# GETs that cost the stage process real work (recorder windows, traces, exports): another
# site's page must not make a browser fire them either (a cross-site <img> sends no Origin,
# but its Sec-Fetch-Site says where it came from).
COSTLY_GETS = re.compile(r"^/api/(recorder|moves/[^/]+/trace|runs/[^/]+/(csv|trace\.h5)|events)$")


def _needs_origin_check(scope: Scope) -> bool:
    if scope["type"] == "websocket" or scope.get("method", "GET") not in SAFE_METHODS:
        return True
    return bool(COSTLY_GETS.match(scope.get("path", "")))


class OriginMiddleware:
    """Host allowlist, Origin / Sec-Fetch-Site checks and security headers (module docstring)."""

    def __init__(self, app: ASGIApp, policy: HostPolicy) -> None:
        self.app = app
        self.policy = policy

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        host = Headers(scope=scope).get("host")
        if not (self.policy.allows(host) or (host == "testserver" and _in_process(scope))):
            await _refuse(scope, receive, send, f"Host {host!r} is not allowed")
            return
        if _needs_origin_check(scope):
            reason = cross_origin_reason(scope)
            if reason is not None:
                await _refuse(scope, receive, send, f"cross-origin request refused ({reason})")
                return
        if scope["type"] == "http":
            send = _with_security_headers(send)
        await self.app(scope, receive, send)


async def _refuse(scope: Scope, receive: Receive, send: Send, why: str) -> None:
    client = scope.get("client")
    method = scope.get("method", "WEBSOCKET")
    log.warning("refused %s %s from %s: %s", method, scope.get("path"), client, why)
    if scope["type"] == "websocket":  # closing before accept: the handshake gets a 403
        await send({"type": "websocket.close", "code": 1008, "reason": why[:120]})
        return
    response = JSONResponse({"detail": why, "error": "Forbidden"}, status_code=403)
    await response(scope, receive, _with_security_headers(send))


def _with_security_headers(send: Send) -> Send:
    async def wrapped(message: Message) -> None:
        if message["type"] == "http.response.start":
            headers = MutableHeaders(scope=message)
            for name, value in SECURITY_HEADERS:
                if name not in headers:
                    headers.append(name, value)
        await send(message)

    return wrapped
