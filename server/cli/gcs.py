"""``microstage gcs survey``: a read-only first contact with a PI GCS 2.0 controller.

It asks every query the console would ask at connect and more (``server.gcs.survey``; the
list is in ``docs/gcs.md``), times 1 000 idle ticks as the console would run them, and
writes one JSON report with the raw bytes of every answer. It sends no set command: it
never moves, switches or configures the controller, so a lab can run it on a controller
before the console ever drives it, and send the file back.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from server.gcs import GCSError, parse_address
from server.gcs.survey import survey

NAME = "gcs"
HELP = "talk to a PI GCS 2.0 controller without the console: `gcs survey` (read-only)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="gcs_command", required=True)
    p = sub.add_parser("survey", help="ask only queries, time idle ticks, write a JSON report")
    p.add_argument("--gcs-address", required=True, help="HOST:PORT of the controller")
    p.add_argument("--out", required=True, type=Path, help="the JSON report to write")
    p.add_argument("--timeout-s", type=float, default=2.0, help="how long an answer may take")
    p.add_argument("--ticks", type=int, default=1000, help="idle ticks to time (default 1000)")
    p.add_argument(
        "--probe-channels",
        nargs=3,
        default=["4", "5", "6"],
        metavar="CH",
        help="input channels of the eddy-current probes (default 4 5 6)",
    )


def main(args: argparse.Namespace) -> int:
    try:
        host, port = parse_address(args.gcs_address)
        if not 0 < args.timeout_s <= 30:
            raise ValueError("--timeout-s must be in (0, 30]")
        if not 1 <= args.ticks <= 1_000_000:
            raise ValueError("--ticks must be 1…1000000")
    except ValueError as exc:
        print(f"microstage gcs survey: {exc}", file=sys.stderr)
        return 2
    try:
        report = survey(host, port, args.timeout_s, tuple(args.probe_channels), args.ticks)
    except (GCSError, OSError) as exc:
        print(f"microstage gcs survey: {host}:{port}: {exc}", file=sys.stderr)
        return 1
    text = json.dumps(_finite(report), indent=1, ensure_ascii=False, allow_nan=False)
    args.out.write_text(text + "\n", encoding="utf-8")
    print(_summary(report, args.out, len(text)))
    return 0


def _finite(value: object) -> object:
    """The report as strict JSON: a non-finite number (a controller may answer ``nan``)
    becomes null; its raw answer is kept beside it."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def _summary(report: dict[str, object], out: Path, size: int) -> str:
    findings = report["findings"]
    ticks = report["ticks"]
    assert isinstance(findings, dict)
    assert isinstance(ticks, dict)
    answers = report["answers"]
    assert isinstance(answers, list)
    lines = [f"wrote {out} ({size} bytes): {len(answers)} answers"]
    if "identity" in findings:
        lines.append(f"identity: {findings['identity']}")
    if ticks:
        lines.append(
            f"idle tick: median {ticks['median_ms']:.3f} ms, p99 {ticks['p99_ms']:.3f} ms, "
            f"{ticks['round_trips_per_tick']:.2f} round trips; loop rate "
            f"{findings.get('loop_rate_hz')} Hz"
        )
    for key in ("unsafe", "notes"):
        lines += [f"{key}: {item}" for item in findings.get(key, [])]
    for item in findings.get("degraded", []):
        lines.append(f"degraded: {item['feature']}: {item['reason']}")
    if "connect_would_fail" in findings:
        lines.append(f"the console could not connect: {findings['connect_would_fail']}")
    return "\n".join(lines)
