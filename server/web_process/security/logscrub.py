"""Tokens never reach the logs: uvicorn's access and websocket lines carry the full URL.

A ``logging.Filter`` on uvicorn's loggers rewrites ``token=<value>`` (in the message and
in its arguments) to ``token=[secret]`` before any handler formats the record; it also
hides a bearer token should a message ever include an ``Authorization`` header.
"""

from __future__ import annotations

import logging
import re

REDACTED = "[secret]"
SCRUBBED_LOGGERS = ("uvicorn.access", "uvicorn.error", "uvicorn")
# ``token=`` as a query or a path parameter (``;token=``), its letters written plainly or
# percent-encoded (``tok%65n=``): every spelling a server might decode to the same name.
_TOKEN_QUERY = re.compile(
    r"(?i)((?<![A-Za-z0-9])(?:t|%74)(?:o|%6f)(?:k|%6b)(?:e|%65)(?:n|%6e)=)[^&;\s\"']+"
)
_BEARER = re.compile(r"(?i)(\bbearer\s+)[A-Za-z0-9._~+/=-]+")


def scrub(text: str) -> str:
    """``text`` with every token value replaced by ``[secret]``."""
    return _BEARER.sub(rf"\g<1>{REDACTED}", _TOKEN_QUERY.sub(rf"\g<1>{REDACTED}", text))


def _scrubbed(arg: object) -> object:
    """``arg``, or its text scrubbed where that text carries a token (numbers stay numbers)."""
    if isinstance(arg, int | float) or arg is None:
        return arg
    text = str(arg)
    clean = scrub(text)
    return arg if clean == text else clean


class TokenScrubber(logging.Filter):
    """Rewrites a record's message and arguments so no token value is logged."""

    def filter(self, record: logging.LogRecord) -> bool:
        # Each argument as it will read (a URL object, a path), scrubbed where it carries a
        # token: the arguments keep their number, which a formatter may rely on (uvicorn's
        # access lines unpack theirs).
        if isinstance(record.msg, str):
            record.msg = scrub(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(_scrubbed(a) for a in record.args)
        elif isinstance(record.args, dict):
            record.args = {k: _scrubbed(v) for k, v in record.args.items()}
        return True


def install(names: tuple[str, ...] = SCRUBBED_LOGGERS) -> None:
    """Put one scrubber on each named logger and on every handler of the root logger, so
    records of any module's logger (a warning naming a refused path) pass one too
    (idempotent: safe to call at every start)."""
    for filtered in [logging.getLogger(n) for n in names] + list(logging.getLogger().handlers):
        if not any(isinstance(f, TokenScrubber) for f in filtered.filters):
            filtered.addFilter(TokenScrubber())
