"""Fly-scan the stage from bluesky: a raster the console follows by itself, one event per line.

Start the console first (``make run`` or ``microstage serve``), install the extra
(``pip install '.[bluesky]'``), then::

    .venv/bin/python examples/bluesky_fly_scan.py [--url http://127.0.0.1:8000] [--json]

The scan is an ophyd-async flyer (``server.client.ophyd.MicrostageFlyer``): ``prepare``
verifies the path against the stage's limits (a refusal names the limit, the PZT or axis
and how many times slower it would fit), ``kickoff`` starts it (the simulated stage's loop
streams it; a PI controller plays it on its wave generator), ``complete`` waits for its
end, and ``collect`` gives an event per line with its RMS tracking error. With ``--json`` it
prints one line, ``{"scan_id": ..., "lines": N, "rms_measured_um": ..., "events": [...]}``.
The token, when the console needs one, comes from ``MICROSTAGE_TOKEN``.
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

from server.client import Client, ClientError, ScanRequest
from server.client.ophyd import MicrostageFlyer

Row = dict[str, Any]
STREAM = "lines"


def fly_plan(flyer: MicrostageFlyer, request: ScanRequest) -> Generator[Msg, Any, Any]:
    """Verify (prepare), then fly: kickoff, complete, collect the lines."""
    yield from bps.prepare(flyer, request, wait=True)
    return (yield from bp.fly([flyer], stream_name=STREAM, collect=True))


def request_of(args: argparse.Namespace) -> ScanRequest:
    return ScanRequest(
        pattern=args.pattern,
        size_um=(args.size_um[0], args.size_um[1]),
        lines=args.lines,
        points_per_line=args.points_per_line,
        line_rate_hz=args.line_rate_hz,
        loop=args.loop,
        feedforward=not args.no_feedforward,
    )


def run_fly_scan(args: argparse.Namespace) -> dict[str, Any]:
    """The scan's id, its line events and its summary."""
    with Client(args.url, client_name="bluesky_fly_scan.py") as console:
        console.reset()  # clear a halt left by an earlier script; nothing moves
    RE = RunEngine({}, call_returns_result=True)
    rows: list[Row] = []
    RE.subscribe(lambda kind, doc: rows.extend(_rows(kind, doc)))
    with init_devices():
        flyer = MicrostageFlyer(args.url, client_name="bluesky_fly_scan.py", name="scan")
    try:
        RE(fly_plan(flyer, request_of(args)))
    finally:
        call_in_bluesky_event_loop(flyer.close())
    scan = flyer.scan
    if scan is None or scan.summary is None:
        raise ClientError("the scan ended without a record to judge")
    return {"scan_id": scan.id, "lines": len(scan.lines), "rms_measured_um":
            scan.rms_measured_um, "rms_true_um": scan.summary.get("rms_true_um"),
            "events": rows}  # fmt: skip


def _rows(kind: str, doc: dict[str, Any]) -> list[Row]:
    """An event page's rows, named without the device's prefix."""
    if kind != "event_page":
        return []
    data = doc["data"]
    n = len(next(iter(data.values()), []))
    return [{k.removeprefix("scan-"): v[i] for k, v in data.items()} for i in range(n)]


def print_table(out: dict[str, Any]) -> None:
    print(f"scan {out['scan_id']}: {out['lines']} lines, RMS tracking error "
          f"{out['rms_measured_um'] * 1e3:.1f} nm measured")  # fmt: skip
    print(f"{'line':>5} {'rms measured nm':>16} {'rms true nm':>12}")
    for r in out["events"]:
        print(f"{r['line']:>5} {r['rms_measured_um'] * 1e3:>16.1f} {r['rms_true_um'] * 1e3:>12.1f}")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000", help="the console")
    parser.add_argument("--json", action="store_true", help="one JSON line instead of a table")
    parser.add_argument("--pattern", default="raster",
                        choices=["raster", "snake", "spiral", "lissajous"])  # fmt: skip
    parser.add_argument("--size-um", type=float, nargs=2, default=(10.0, 10.0), help="W H")
    parser.add_argument("--lines", type=int, default=20, help="number of lines")
    parser.add_argument("--points-per-line", type=int, default=100)
    parser.add_argument("--line-rate-hz", type=float, default=10.0, help="lines per second")
    parser.add_argument("--loop", choices=["open", "closed"], default="closed")
    parser.add_argument("--no-feedforward", action="store_true", help="no inverse-model lag")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        out = run_fly_scan(args)
    except (ClientError, FailedStatus, NotConnectedError) as exc:
        cause = exc.__cause__ if isinstance(exc, FailedStatus) and exc.__cause__ else exc
        print(f"bluesky_fly_scan: {cause}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(out))
    else:
        print_table(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
