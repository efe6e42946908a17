"""The web side's defences installed on an app in one call, in the order they must run.

Outermost first: the Host allowlist and Origin checks (``server.web_process.security.origin``)
answer before
anything else, then the token (``server.web_process.security.tokens``); the log scrubber keeps
tokens out of
uvicorn's access lines. ``create_app`` calls ``install_security`` once.
"""

from __future__ import annotations

from fastapi import FastAPI

from server.common.settings import Settings
from server.web_process.security import logscrub
from server.web_process.security.origin import HostPolicy, OriginMiddleware
from server.web_process.security.tokens import TokenMiddleware


def install_security(app: FastAPI, settings: Settings) -> None:
    """Add the token, then the origin middleware (Starlette runs the last added first)."""
    logscrub.install()
    app.add_middleware(TokenMiddleware, token=settings.token_value(), port=settings.port)
    policy = HostPolicy(settings.host, settings.allowed_hosts)
    app.add_middleware(OriginMiddleware, policy=policy)
