"""``microstage experiment random-points``: Tables II/III on the simulated stage."""

from __future__ import annotations

import argparse
import functools
import math
import time
from typing import Any

from server.cli import forked
from server.cli.experiments import help_for
from server.cli.stage_session import add_stage_arguments, live, sessions
from sim import paper
from sim.controller import ControllerConfig, LoopMode
from sim.experiments.random_points import (
    DEFAULT_SETTLE_S,
    RandomPointsResult,
    merge,
    random_points,
)
from sim.types import POSE_FIELDS

NAME = "random-points"
HELP = help_for(NAME)

_LOOPS: dict[str, tuple[LoopMode, ...]] = {
    "open": ("open",),
    "closed": ("closed",),
    "both": ("open", "closed"),
}
_UNITS = {"x_um": "µm", "y_um": "µm", "gamma_urad": "µrad"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_stage_arguments(parser)
    parser.add_argument("--n", type=int, default=11, help="number of points (default 11)")
    parser.add_argument("--seed", type=int, default=1, help="points and noise seed (default 1)")
    parser.add_argument("--loop", choices=tuple(_LOOPS), default="both", help="default both")
    parser.add_argument(
        "--settle-s",
        type=float,
        default=DEFAULT_SETTLE_S,
        help=f"time at each point before the reading, s (default {DEFAULT_SETTLE_S:g})",
    )
    parser.add_argument(
        "--plot", metavar="FILE", help="also draw Figure 7 and Table II (FILE.png, .svg or .pdf)"
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=0,
        help="processes for the loop modes on the simulated stage, each on its own fresh stage"
        " as in turn (same results); default 0: one per mode while cores are idle, 1: in turn",
    )


def run(args: argparse.Namespace) -> dict[str, Any]:
    if args.n < 1:
        raise ValueError("--n must be at least 1")
    if not args.settle_s > 0:
        raise ValueError("--settle-s must be positive")
    if args.jobs < 0:
        raise ValueError("--jobs must be 0 (one per loop mode on idle cores) or more")
    start = time.perf_counter()
    loops = _LOOPS[args.loop]
    with sessions(args) as factory:
        if factory is None:  # the simulator: a fresh stage per mode, so modes run apart
            jobs = args.jobs if args.jobs else forked.default_jobs(len(loops))
            config = ControllerConfig()  # once: validating one costs ~4 ms
            parts = [functools.partial(_one_mode, args, mode, config) for mode in loops]
            result = merge(forked.run_parts(parts, jobs))
        else:  # one stage for the whole experiment: its modes in turn
            result = random_points(args.n, args.seed, loops, settle_s=args.settle_s,
                                   sessions=factory)  # fmt: skip
    out = result.to_dict()
    if live(args):  # the simulator's keys stay as they were
        out["stage"] = args.stage
    out["wall_s"] = time.perf_counter() - start
    if args.plot:
        from server.cli.plot_points import plot_points  # matplotlib: optional, slow to import

        out["plot"] = str(plot_points(out, args.plot))
    return out


def _one_mode(
    args: argparse.Namespace, mode: LoopMode, config: ControllerConfig
) -> RandomPointsResult:
    return random_points(args.n, args.seed, (mode,), config=config, settle_s=args.settle_s)


def _points_table(mode: str, loop: dict[str, Any]) -> list[str]:
    lines = [
        f"end-effector {mode} loop",
        f"{'pt':>3} {'x desired':>10} {'x meas':>9} {'y desired':>10} {'y meas':>9}"
        f" {'γ desired':>10} {'γ meas':>9} {'|Δx| µm':>8} {'|Δy| µm':>8} {'|Δγ| µrad':>9}",
    ]
    for i, p in enumerate(loop["points"], start=1):
        d, m, e = p["desired"], p["measured"], p["abs_error"]
        lines.append(
            f"{i:>3} {d['x_um']:10.3f} {m['x_um']:9.3f} {d['y_um']:10.3f} {m['y_um']:9.3f}"
            f" {d['gamma_urad']:10.2f} {m['gamma_urad']:9.2f}"
            f" {e['x_um']:8.3f} {e['y_um']:8.3f} {e['gamma_urad']:9.2f}"
        )
    return lines


def render(result: dict[str, Any]) -> str:
    loops = result["loops"]
    lines = [
        f"Tables II/III on the simulated stage: {result['n']} random points, seed {result['seed']}"
        f" ({result['simulated_s']:.1f} s simulated in {result['wall_s']:.2f} s)",
        "",
    ]
    for mode, loop in loops.items():
        lines += [*_points_table(mode, loop), ""]
    head = f"{'Table III: mean |error|':26}"
    for mode in loops:
        head += f"{mode + ' ours':>14}{mode + ' true':>14}{mode + ' paper':>14}"
    lines.append(head)
    for f in POSE_FIELDS:
        row = f"{f.split('_')[0] + ' (' + _UNITS[f] + ')':26}"
        for mode, loop in loops.items():
            ref = paper.TABLE3_MEAN_ABS_ERROR[mode][f]
            truth = loop["mean_true_abs_error"]
            ours, true = loop["mean_abs_error"][f], math.nan if truth is None else truth[f]
            row += f"{ours:14.3f}{true:14.4f}{ref:14.2f}"
        lines.append(row)
    lines.append(
        "ours: one eddy-current reading per point, as the paper; true: the simulator's truth."
    )
    if "plot" in result:
        lines.append(f"figure: {result['plot']}")
    return "\n".join(lines)
