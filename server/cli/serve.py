"""``microstage serve``: the console as two supervised processes (stage and web); prints its URL.

``--epics-prefix PREFIX:`` adds a third, the EPICS IOC (``server.epics``), serving the stage
as motor records on loopback unless ``--epics-interfaces`` names other addresses.
``--single-process`` runs both sides in one process (``server.in_process``), for debugging.
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from server.common.settings import Settings, unknown_environment
from server.common.store import StorageError, check_data_dir
from server.stage_process.backends import registry as backends
from server.supervisor.supervisor import Supervisor
from server.web_process.security.tokens import ensure_token, url_with_token

NAME = "serve"
HELP = "serve the console (stage process + web process: REST API, websocket, page)"

_FLAGS = (
    "host", "port", "stage", "data_dir", "loop_hz", "ws_hz", "seed", "clock", "epics_prefix",
    "epics_hz",
)  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", help="bind address (default 127.0.0.1; others need a token)")
    parser.add_argument("--port", type=int, help="TCP port (default 8000)")
    backends.add_arguments(parser)  # --stage, and each backend's own flags
    parser.add_argument("--data-dir", type=Path, help="directory of the SQLite store (./data)")
    parser.add_argument("--loop-hz", type=float, help="outer control-loop rate (default 1000)")
    parser.add_argument("--ws-hz", type=float, help="websocket snapshot rate (default 30)")
    parser.add_argument("--seed", type=int, help="noise seed of the simulated stage")
    parser.add_argument("--clock", choices=["wall", "virtual"], help=argparse.SUPPRESS)
    parser.add_argument("--no-3d", action="store_true", help="do not start the viser 3D scene")
    parser.add_argument(
        "--no-twin", action="store_true", help="run without the digital twin beside the stage"
    )
    parser.add_argument(
        "--twin-halt-on-alarm", action="store_true", help="halt the stage on a twin alarm"
    )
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
    parser.add_argument(
        "--epics-prefix",
        metavar="PREFIX",
        help="also serve the stage as EPICS motor records PREFIX:X, PREFIX:Y, PREFIX:GAMMA "
        "(an IOC process; needs the epics extra)",
    )
    parser.add_argument(
        "--epics-interfaces",
        metavar="ADDR[,ADDR]",
        help="addresses the IOC serves Channel Access on (default 127.0.0.1: Channel Access "
        "has no authentication; 0.0.0.0 is every interface)",
    )
    parser.add_argument("--epics-hz", type=float, help="rate of the IOC's readback monitors (10)")


def settings_from(args: argparse.Namespace) -> Settings:
    """Environment (MICROSTAGE_*) first, then the flags given on the command line."""
    given: dict[str, Any] = {k: getattr(args, k) for k in _FLAGS if getattr(args, k) is not None}
    if args.no_3d:
        given["view3d"] = False
    if getattr(args, "no_twin", False):
        given["twin"] = False
    if getattr(args, "twin_halt_on_alarm", False):
        given["twin_halt_on_alarm"] = True
    if getattr(args, "allowed_hosts", None):
        given["allowed_hosts"] = tuple(args.allowed_hosts)
    if getattr(args, "epics_interfaces", None):
        given["epics_interfaces"] = tuple(a.strip() for a in args.epics_interfaces.split(","))
    settings = ensure_token(Settings(**given))
    options = backends.options_from_args(args, settings.stage)
    if options:
        merged = {**settings.stage_options, **options}
        settings = settings.model_copy(update={"stage_options": merged})
    backends.options(settings)  # a missing or invalid option fails here, before any process
    return settings


def main(args: argparse.Namespace) -> int:
    typos = unknown_environment(os.environ, backends.known_variables())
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
    if settings.epics_prefix is not None:
        if args.single_process or settings.clock == "virtual":
            print("microstage serve: the EPICS IOC needs the two-process layout", file=sys.stderr)
            return 2
        reach = ", ".join(settings.epics_interfaces)
        print(
            f"  EPICS IOC: {settings.epics_prefix}X, {settings.epics_prefix}Y, "
            f"{settings.epics_prefix}GAMMA on {reach}"
            + (" (loopback only)" if settings.epics_loopback else ""),
            flush=True,
        )
        if not settings.epics_loopback:
            print("  Channel Access has no authentication: anyone who reaches these "
                  "addresses can move the stage", flush=True)  # fmt: skip
    if args.single_process or settings.clock == "virtual":
        from server.in_process import create_app
        from server.web_process.http_server import console_server

        app = create_app(settings)
        console_server(app, settings.host, settings.port).run()
        return 0
    return Supervisor(settings).run()
