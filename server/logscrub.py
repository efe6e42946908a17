"""Tokens never reach the logs: uvicorn's access and websocket lines carry the full URL.

A ``logging.Filter`` on uvicorn's loggers rewrites ``token=<value>`` (in the message and
in its arguments) to ``token=[secret]`` before any handler formats the record; it also
hides a bearer token should a message ever include an ``Authorization`` header.
"""

from __future__ import annotations

import logging
import re
from typing import Any

REDACTED = "[secret]"
SCRUBBED_LOGGERS = ("uvicorn.access", "uvicorn.error", "uvicorn")
_TOKEN_QUERY = re.compile(r"(?i)(\btoken=)[^&\s\"']+")
_BEARER = re.compile(r"(?i)(\bbearer\s+)[A-Za-z0-9._~+/=-]+")


def scrub(text: str) -> str:
    """``text`` with every token value replaced by ``[secret]``."""
    return _BEARER.sub(rf"\g<1>{REDACTED}", _TOKEN_QUERY.sub(rf"\g<1>{REDACTED}", text))


def _scrub_arg(arg: Any) -> Any:
    return scrub(arg) if isinstance(arg, str) else arg


class TokenScrubber(logging.Filter):
    """Rewrites a record's message and arguments so no token value is logged."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = scrub(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(_scrub_arg(a) for a in record.args)
        elif isinstance(record.args, dict):
            record.args = {k: _scrub_arg(v) for k, v in record.args.items()}
        return True


def install(names: tuple[str, ...] = SCRUBBED_LOGGERS) -> None:
    """Put one scrubber on each named logger (idempotent: safe to call at every start)."""
    for name in names:
        logger = logging.getLogger(name)
        if not any(isinstance(f, TokenScrubber) for f in logger.filters):
            logger.addFilter(TokenScrubber())
