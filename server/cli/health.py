"""``microstage health``: exit 0 when a console answers at the given URL (for container probes).

A 401 counts as alive: the server is up and guarding itself; the probe sends
``MICROSTAGE_TOKEN`` when it is set, so a configured token gives the full health answer.
"""

from __future__ import annotations

import argparse
import os
import sys

import httpx

NAME = "health"
HELP = "check that a console answers (exit 0) at --url, for container health probes"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--url", default="http://127.0.0.1:8000", help="the console's base URL")
    parser.add_argument("--timeout-s", type=float, default=3.0, help="give up after this long")


def main(args: argparse.Namespace) -> int:
    if not args.timeout_s > 0:
        print("microstage health: require --timeout-s > 0", file=sys.stderr)
        return 2
    token = os.environ.get("MICROSTAGE_TOKEN")
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    try:
        reply = httpx.get(
            args.url.rstrip("/") + "/api/health", headers=headers, timeout=args.timeout_s
        )
    except httpx.HTTPError as exc:
        print(f"microstage health: no answer from {args.url}: {exc}", file=sys.stderr)
        return 1
    alive = reply.status_code in (200, 401)
    print(f"{args.url}: HTTP {reply.status_code} {reply.text[:200]}")
    return 0 if alive else 1
