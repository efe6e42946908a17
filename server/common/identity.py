"""Who is asking: the name a page gave once, or ``script:<address>``, for control and the log.

A page names its operator once (``POST /api/control/claim`` with a name); the name is
kept in a cookie scoped like the token's (by port), so the page's requests, its
websocket and the proxied 3D view all carry it. A client without one (curl, httpx, a lab
script) is ``script:<its address>``. This is coordination, not authentication (the token
is that): it decides who holds control and what the event log says.

A *source* string, as the loop and the event log take it, is the identity, optionally
followed by ``#<label>`` (an ``X-Client`` header, or ``viser`` for a click); control
compares identities only (``holder_of``).
"""

from __future__ import annotations

import re

OPERATOR_COOKIE_PREFIX = "microstage_operator_"
OPERATOR_HEADER = "x-operator"
SCRIPT_PREFIX = "script:"
# No ":" (so never "script:..." or "run:..."), no "#" (the label separator), no space
# (a cookie value as it is).
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,31}$")


def operator_cookie(port: int) -> str:
    return f"{OPERATOR_COOKIE_PREFIX}{port}"


def valid_name(name: str) -> bool:
    return bool(NAME_PATTERN.fullmatch(name))


def script_identity(host: str) -> str:
    return f"{SCRIPT_PREFIX}{host}"


def holder_of(source_name: str) -> str:
    """The identity in a source string: what control is held by."""
    return source_name.partition("#")[0]
