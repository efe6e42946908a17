"""``microstage serve``: the console as two supervised processes (stage and web); prints its URL.

``--single-process`` keeps the old layout (the loop in the web process), for debugging.
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from server.security import ensure_token, url_with_token
from server.settings import Settings, unknown_environment
from server.stages import available
from server.store import StorageError, check_data_dir
from server.supervisor import Supervisor

NAME = "serve"
HELP = "serve the console (stage process + web process: REST API, websocket, page)"

_FLAGS = ("host", "port", "stage", "data_dir", "loop_hz", "ws_hz", "seed", "clock", "gcs_address",
          "gcs_timeout_s")  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", help="bind address (default 127.0.0.1; others need a token)")
    parser.add_argument("--port", type=int, help="TCP port (default 8000)")
    parser.add_argument("--stage", choices=available(), help="stage backend (default sim)")
    parser.add_argument(
        "--gcs-address", help="HOST:PORT of the PI GCS 2.0 controller (--stage gcs)"
    )
    parser.add_argument(
        "--gcs-probe-channels", type=int, nargs=3, metavar="CH",
        help="controller inputs of eddy-current probes 1-3 (default 4 5 6)",
    )  # fmt: skip
    parser.add_argument("--gcs-timeout-s", type=float, help="GCS answer timeout (default 2)")
    parser.add_argument("--data-dir", type=Path, help="directory of the SQLite store (./data)")
    parser.add_argument("--loop-hz", type=float, help="outer control-loop rate (default 1000)")
    parser.add_argument("--ws-hz", type=float, help="websocket snapshot rate (default 30)")
    parser.add_argument("--seed", type=int, help="noise seed of the simulated stage")
    parser.add_argument("--clock", choices=["wall", "virtual"], help=argparse.SUPPRESS)
    parser.add_argument("--no-3d", action="store_true", help="do not start the viser 3D scene")
    parser.add_argument(
        "--single-process", action="store_true", help="run the loop inside the web process"
    )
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
    if args.gcs_probe_channels is not None:
        given["gcs_probe_channels"] = tuple(args.gcs_probe_channels)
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
    url = url_with_token(settings)
    print(f"microstage console on the {settings.stage} stage: open {url}", flush=True)
    print(f"  API docs {url.split('?')[0]}docs   data in {settings.data_dir.resolve()}", flush=True)
    if not settings.loopback:
        remote = url.replace("127.0.0.1", socket.gethostname(), 1)
        print(f"  from other machines: {remote}", flush=True)
        print("  bound beyond loopback: every request must carry the token", flush=True)
    if args.single_process or settings.clock == "virtual":
        from server.app import create_app
        from server.web_server import console_server

        app = create_app(settings)
        console_server(app, settings.host, settings.port).run()
        return 0
    return Supervisor(settings).run()
