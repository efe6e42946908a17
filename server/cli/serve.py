"""``microstage serve``: run the console's backend (one uvicorn worker) and print its URL."""

from __future__ import annotations

import argparse
import os
import socket
import sys
from pathlib import Path
from typing import Any

import uvicorn
from pydantic import ValidationError

from server.security import ensure_token, url_with_token
from server.settings import Settings, unknown_environment
from server.store import StorageError, check_data_dir

NAME = "serve"
HELP = "serve the console (REST API, websocket, page) on the simulated stage"

_FLAGS = ("host", "port", "stage", "data_dir", "loop_hz", "ws_hz", "seed", "clock")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", help="bind address (default 127.0.0.1; others need a token)")
    parser.add_argument("--port", type=int, help="TCP port (default 8000)")
    parser.add_argument("--stage", choices=["sim"], help="stage backend (default sim)")
    parser.add_argument("--data-dir", type=Path, help="directory of the SQLite store (./data)")
    parser.add_argument("--loop-hz", type=float, help="outer control-loop rate (default 1000)")
    parser.add_argument("--ws-hz", type=float, help="websocket snapshot rate (default 30)")
    parser.add_argument("--seed", type=int, help="noise seed of the simulated stage")
    parser.add_argument("--clock", choices=["wall", "virtual"], help=argparse.SUPPRESS)
    parser.add_argument("--no-3d", action="store_true", help="do not start the viser 3D scene")
    parser.add_argument(
        "--allowed-host",
        action="append",
        dest="allowed_hosts",
        metavar="NAME",
        help="also answer to this Host name (repeatable; loopback names always are)",
    )


def settings_from(args: argparse.Namespace) -> Settings:
    """Environment (MICROSTAGE_*) first, then the flags given on the command line."""
    given: dict[str, Any] = {k: getattr(args, k) for k in _FLAGS if getattr(args, k) is not None}
    if args.no_3d:
        given["view3d"] = False
    if getattr(args, "allowed_hosts", None):
        given["allowed_hosts"] = tuple(args.allowed_hosts)
    return ensure_token(Settings(**given))


def main(args: argparse.Namespace) -> int:
    typos = unknown_environment(os.environ)
    if typos:
        print(f"microstage serve: unknown setting(s) in the environment: {typos}", file=sys.stderr)
        return 2
    try:
        settings = settings_from(args)
    except (ValidationError, ValueError) as exc:
        print(f"microstage serve: invalid settings:\n{exc}", file=sys.stderr)
        return 2
    try:  # before the banner: an operator must not be sent to a console that records nothing
        check_data_dir(settings.data_dir)
    except StorageError as exc:
        print(f"microstage serve: {exc}", file=sys.stderr)
        return 2
    from server.app import create_app

    app = create_app(settings)
    url = url_with_token(settings)
    print(f"microstage console on the {settings.stage} stage: open {url}", flush=True)
    print(f"  API docs {url.split('?')[0]}docs   data in {settings.data_dir.resolve()}", flush=True)
    if not settings.loopback:
        remote = url.replace("127.0.0.1", socket.gethostname(), 1)
        print(f"  from other machines: {remote}", flush=True)
        print("  bound beyond loopback: every request must carry the token", flush=True)
    # No proxy headers: the event log names the real peer, never an X-Forwarded-For claim.
    uvicorn.run(
        app,
        host=settings.host,
        port=settings.port,
        workers=1,
        log_level="info",
        proxy_headers=False,
    )
    return 0
