"""``microstage experiment table1``: Table I, linear vs non-linear model, beside the paper's."""

from __future__ import annotations

import argparse
import math
from typing import Any

from server.cli.experiments import help_for
from sim import paper
from sim.experiments.table1 import LINEAR_MODEL_NAMES, TABLE1_STROKE_UM, table1

NAME = "table1"
HELP = help_for(NAME)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--stroke-um",
        type=float,
        default=TABLE1_STROKE_UM,
        metavar="S",
        help=f"extend each PZT 0 … S µm (default {TABLE1_STROKE_UM:g}: reproduces Table I's Δγ)",
    )
    parser.add_argument(
        "--step-um", type=float, default=paper.FIGURE5_STEP_UM, help="step, µm (default 1)"
    )
    parser.add_argument(
        "--linear",
        choices=LINEAR_MODEL_NAMES,
        default="linearised",
        help="linear model: the geometry's exact linearisation (default) or the printed eq. 3",
    )


def run(args: argparse.Namespace) -> dict[str, Any]:
    return table1(args.stroke_um, args.step_um, args.linear).to_dict()


def _paper_row(pzt: int) -> tuple[float, float, float, float]:
    dx, dy, dg = paper.TABLE1_MAX_DIFF[pzt]
    return dx, dy, math.hypot(dx, dy), dg


def render(result: dict[str, Any]) -> str:
    lines = [
        "Table I: max |linear − non-linear|, each PZT extended alone "
        f"0 … {result['stroke_um']:g} µm in {result['step_um']:g} µm steps",
        f"linear model: {result['linear_model']}",
        f"{'':5}{'Δx nm':>16}{'Δy nm':>16}{'|Δx,Δy| nm':>16}{'Δγ µrad':>16}{'Δγ %':>16}",
        f"{'PZT':5}" + f"{'ours':>8}{'paper':>8}" * 5,
    ]
    for row in result["rows"]:
        dx, dy, dxy, dg = _paper_row(row["pzt"])
        pairs = (
            (row["dx_nm"], dx),
            (row["dy_nm"], dy),
            (row["dxy_nm"], dxy),
            (row["dgamma_urad"], dg),
        )
        cells = "".join(f"{ours:8.2f}{theirs:8.2f}" for ours, theirs in pairs)
        lines.append(
            f"{row['pzt']:<5}{cells}{row['dgamma_percent']:8.3f}{paper.TABLE1_DGAMMA_PERCENT:8.3f}"
        )
    lines.append(
        "The paper's rows are one vector rotated by 120° (|Δx,Δy| equal); our split into "
        "Δx and Δy differs."
    )
    return "\n".join(lines)
