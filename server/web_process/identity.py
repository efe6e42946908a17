"""Who is asking, read off a request: the page's named operator, or ``script:<address>``.

The names and the rules are ``server.common.identity``'s (the stage process decides
control by them); reading them from headers and cookies is the web side's.
"""

from __future__ import annotations

import re

from starlette.requests import HTTPConnection

from server.common.identity import OPERATOR_HEADER, operator_cookie, script_identity, valid_name

_LABEL = re.compile(r"[^A-Za-z0-9 ._@/-]")
_MAX_LABEL = 64


def identity(conn: HTTPConnection, port: int) -> str:
    """The operator's name (header, else cookie) when valid, else ``script:<peer address>``."""
    for name in (conn.headers.get(OPERATOR_HEADER), conn.cookies.get(operator_cookie(port))):
        if name is not None and valid_name(name.strip()):
            return name.strip()
    return script_identity(conn.client.host if conn.client else "unknown")


def source(conn: HTTPConnection, port: int) -> str:
    """The identity, labelled with the ``X-Client`` a script may give itself."""
    label = _LABEL.sub("", conn.headers.get("x-client", ""))[:_MAX_LABEL].strip()
    who = identity(conn, port)
    return f"{who}#{label}" if label else who
