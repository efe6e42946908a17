"""``microstage experiment workspace``: section 6's reachable workspace beside ours."""

from __future__ import annotations

import argparse
from typing import Any

from server.cli.experiments import help_for
from sim import paper
from sim.experiments.workspace import stroke_for_quoted_gamma_um, workspace
from sim.linear import JACOBIAN_NAMES

NAME = "workspace"
HELP = help_for(NAME)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--stroke-um",
        type=float,
        default=10.0,
        metavar="MAX",
        help="upper end of every PZT's stroke, µm (default 10: reproduces the quoted workspace)",
    )
    parser.add_argument(
        "--stroke-min-um", type=float, default=0.0, metavar="MIN", help="lower end, µm (default 0)"
    )
    parser.add_argument(
        "--jacobian",
        choices=JACOBIAN_NAMES,
        default="experimental",
        help="eq. 5 (experimental, default) or eq. 3 (theoretical)",
    )


def run(args: argparse.Namespace) -> dict[str, Any]:
    return workspace(args.stroke_um, args.stroke_min_um, args.jacobian).to_dict()


def render(result: dict[str, Any]) -> str:
    lo, hi = result["stroke_um"]
    eq = "eq. 5" if result["jacobian"] == "experimental" else "eq. 3"
    q_lo, q_hi = paper.QUOTED_WORKSPACE_STROKE_UM
    x, y = paper.QUOTED_WORKSPACE_X_UM, paper.QUOTED_WORKSPACE_Y_UM
    g = paper.QUOTED_WORKSPACE_GAMMA_URAD
    quoted = {"x_um": f"±{x:g}", "y_um": f"±{y:g}", "gamma_urad": f"{g:g} … 0"}
    lines = [
        f"Reachable workspace, {result['jacobian']} Jacobian ({eq}), PZT stroke {lo:g} … {hi:g} µm",
        f"{'':12}{'ours min':>10}{'ours max':>10}   paper (quoted for {q_lo:g} … {q_hi:g} µm)",
    ]
    for key, label in (("x_um", "x  µm"), ("y_um", "y  µm"), ("gamma_urad", "γ  µrad")):
        vmin, vmax = result[key]
        lines.append(f"{label:12}{vmin:10.2f}{vmax:10.2f}   {quoted[key]}")
    s = stroke_for_quoted_gamma_um(result["jacobian"])
    lines.append(
        f"The quoted γ of {g:g} µrad needs a stroke of 0 … {s:.2f} µm with {eq}, "
        f"not {q_lo:g} … {q_hi:g} µm."
    )
    return "\n".join(lines)
