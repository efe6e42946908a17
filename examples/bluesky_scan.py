"""Scan the stage from a bluesky plan: 5 points of x at a fixed y and γ, then print a table.

Start the console first (``make run`` or ``microstage serve``), install the extra
(``pip install '.[bluesky]'``), then::

    .venv/bin/python examples/bluesky_scan.py [--url http://127.0.0.1:8000] [--json]

The stage is an ophyd-async device (``server.client.ophyd.Microstage``): ``stage.x``,
``stage.y`` and ``stage.gamma`` are movables whose ``set()`` completes on target, so
``bluesky.plans.scan`` and ``grid_scan`` work as with any motor. Each event reads the
eddy-current pose (the readbacks), the setpoint and, on the simulated stage, the truth.
With ``--json`` it prints one line, ``{"events": [{"setpoint_x_um", "readback_x_um",
"readback_y_um", "readback_gamma_urad"}, ...]}``. The token, when the console needs one,
comes from ``MICROSTAGE_TOKEN``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Generator
from typing import Any

import bluesky.plan_stubs as bps
import bluesky.plans as bp
from bluesky import RunEngine
from bluesky.run_engine import call_in_bluesky_event_loop
from bluesky.utils import FailedStatus, Msg
from ophyd_async.core import NotConnectedError, init_devices

from server.client import Client, ClientError
from server.client.ophyd import LoopMode, Microstage

Row = dict[str, float]


def scan_plan(stage: Microstage, args: argparse.Namespace) -> Generator[Msg, Any, Any]:
    """Loop mode, the start pose (x, y, γ at once), then the scan of x reading the stage."""
    yield from bps.mv(stage.loop_mode, LoopMode(args.loop))
    yield from bps.mv(stage.x, args.start_um, stage.y, args.y_um, stage.gamma, args.gamma_urad)
    return (yield from bp.scan([stage], stage.x, args.start_um, args.stop_um, args.num))


def row(data: dict[str, Any], name: str) -> Row:
    """One event's columns, named with their units."""
    return {
        "setpoint_x_um": data[f"{name}-x-setpoint"],
        "readback_x_um": data[f"{name}-x"],
        "readback_y_um": data[f"{name}-y"],
        "readback_gamma_urad": data[f"{name}-gamma"],
    }


def check_reachable(args: argparse.Namespace) -> None:
    """Ask the console (a dry run) before scanning, so a bad range fails with its reason."""
    with Client(args.url, client_name="bluesky_scan.py") as console:
        console.reset()  # clear a halt left by an earlier script; nothing moves
        for x_um in (args.start_um, args.stop_um):
            checked = console.check(x_um, args.y_um, args.gamma_urad)
            if not checked.reachable:
                raise SystemExit(f"x = {x_um} µm at y = {args.y_um} µm: {checked.message}")


def run_scan(args: argparse.Namespace) -> list[Row]:
    check_reachable(args)
    RE = RunEngine({}, call_returns_result=True)
    rows: list[Row] = []
    RE.subscribe(
        lambda kind, doc: rows.append(row(doc["data"], "stage")) if kind == "event" else None
    )
    with init_devices():
        stage = Microstage(args.url, client_name="bluesky_scan.py")
    try:
        RE(scan_plan(stage, args))
    finally:
        call_in_bluesky_event_loop(stage.close())
    return rows


def print_table(rows: list[Row]) -> None:
    print(f"{'setpoint x µm':>14} {'readback x µm':>14} {'y µm':>9} {'γ µrad':>10}")
    for r in rows:
        print(
            f"{r['setpoint_x_um']:>14.3f} {r['readback_x_um']:>14.4f} "
            f"{r['readback_y_um']:>9.4f} {r['readback_gamma_urad']:>10.2f}"
        )


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000", help="the console")
    parser.add_argument("--json", action="store_true", help="one JSON line instead of a table")
    parser.add_argument("--start-um", type=float, default=-4.0, help="first x (µm)")
    parser.add_argument("--stop-um", type=float, default=4.0, help="last x (µm)")
    parser.add_argument("--num", type=int, default=5, help="number of points")
    parser.add_argument("--y-um", type=float, default=0.0, help="y held during the scan (µm)")
    parser.add_argument("--gamma-urad", type=float, default=-382.0, help="γ held (µrad)")
    parser.add_argument("--loop", choices=["open", "closed"], default="closed")
    args = parser.parse_args(argv)
    if args.num < 1:
        parser.error("--num must be at least 1")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        rows = run_scan(args)
    except (ClientError, FailedStatus, NotConnectedError) as exc:
        cause = exc.__cause__ if isinstance(exc, FailedStatus) and exc.__cause__ else exc
        print(f"bluesky_scan: {cause}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({"events": rows}))
    else:
        print_table(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
