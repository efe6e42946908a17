"""``microstage experiment sweep``: Figure 5's data, and with ``--plot`` the figure itself."""

from __future__ import annotations

import argparse
import logging
from typing import Any

from server.cli.experiments import help_for
from server.cli.stage_session import add_stage_arguments, sessions
from sim import paper
from sim.experiments.sweep import default_curves, sweep
from sim.plant import DEFAULT_STROKE

NAME = "sweep"
HELP = help_for(NAME)

_log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--pzt", type=int, default=1, help="the PZT to extend: 1, 2 or 3")
    parser.add_argument(
        "--stroke-um", type=float, default=paper.FIGURE5_STROKE_UM, help="µm (default 10)"
    )
    parser.add_argument(
        "--step-um", type=float, default=paper.FIGURE5_STEP_UM, help="µm (default 1)"
    )
    parser.add_argument(
        "--plot", metavar="FILE", help="also draw the figure (FILE.png, .svg or .pdf)"
    )
    parser.add_argument(
        "--models-only",
        action="store_true",
        help="leave out the measured and calibrated curves",
    )
    add_stage_arguments(parser)


def run(args: argparse.Namespace) -> dict[str, Any]:
    curves = default_curves()
    with sessions(args) as factory:
        if not args.models_only and args.stroke_um <= DEFAULT_STROKE.max_um:
            from sim.experiments.calibrate import simulated_curves

            curves += simulated_curves(session=factory)
        result = sweep(args.pzt, args.stroke_um, args.step_um, curves).to_dict()
    if args.plot:
        # Imported here: matplotlib is an optional extra and slow to import.
        from server.cli.plotting import plot_sweep

        plot_sweep(result, args.plot)  # an unwritable path: exit 2 in server.cli.experiment
        _log.info("wrote %s", args.plot)
    return result


def _clean(value: float, digits: int) -> float:
    """Rounded, without the "-0.00" that the solver's 1e-11 float floor at rest would print."""
    return round(value, digits) + 0.0


def render(result: dict[str, Any]) -> str:
    curves = result["curves"]
    head = "".join(f"{c['name']:>30}" for c in curves)
    sub = f"{'x µm':>10}{'y µm':>10}{'γ µrad':>10}" * len(curves)
    lines = [
        f"Figure 5: PZT{result['pzt']} extended 0 … {result['stroke_um']:g} µm, the others at 0",
        f"{'':8}{head}",
        f"{'Δl µm':>8}{sub}",
    ]
    for i, ext in enumerate(result["l_um"]):
        cells = "".join(
            f"{_clean(c['x_um'][i], 3):10.3f}{_clean(c['y_um'][i], 3):10.3f}"
            f"{_clean(c['gamma_urad'][i], 2):10.2f}"
            for c in curves
        )
        lines.append(f"{ext:8.2f}{cells}")
    ref = curves[0]
    for c in curves[1:]:
        dx = max(abs(a - b) for a, b in zip(c["x_um"], ref["x_um"], strict=True))
        dy = max(abs(a - b) for a, b in zip(c["y_um"], ref["y_um"], strict=True))
        dg = max(abs(a - b) for a, b in zip(c["gamma_urad"], ref["gamma_urad"], strict=True))
        lines.append(
            f"max |{c['name']} − {ref['name']}|: x {1e3 * dx:.1f} nm, y {1e3 * dy:.1f} nm, "
            f"γ {dg:.2f} µrad"
        )
    return "\n".join(lines)
