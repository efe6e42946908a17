"""``microstage experiment ablation``: which plant term makes which Table III entry."""

from __future__ import annotations

import argparse
from typing import Any

from server.cli.experiments import help_for
from sim.experiments.ablation import LOOPS, TERMS, ablation
from sim.types import POSE_FIELDS

NAME = "ablation"
HELP = help_for(NAME)

_SHORT = {"x_um": "x µm", "y_um": "y µm", "gamma_urad": "γ µrad"}
_MAX_SEEDS = 100


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", type=int, default=5, help="seeds 1…N averaged (default 5)")
    parser.add_argument("--n", type=int, default=11, help="random points per run (default 11)")


def run(args: argparse.Namespace) -> dict[str, Any]:
    if not 1 <= args.seeds <= _MAX_SEEDS:
        raise ValueError(f"--seeds must be in 1…{_MAX_SEEDS}")
    if not 1 <= args.n <= 1000:
        raise ValueError("--n must be in 1…1000")
    return ablation(tuple(range(1, args.seeds + 1)), args.n).to_dict()


def _row(label: str, cells: dict[str, dict[str, float]]) -> str:
    values = [cells[loop][f] for loop in LOOPS for f in POSE_FIELDS]
    return f"{label:26}" + "".join(f"{v:9.4f}" for v in values)


def render(result: dict[str, Any]) -> str:
    seeds = result["seeds"]
    lines = [
        f"Table III mean |error| (one probe reading per point), {result['n']} points, "
        f"mean over seeds {seeds[0]}…{seeds[-1]}",
        "",
        f"{'plant':26}" + "".join(f"{loop + ' ' + d:>9}" for loop in LOOPS for d in "xyγ"),
        f"{'':26}" + "".join(f"{u:>9}" for _ in LOOPS for u in ("µm", "µm", "µrad")),
    ]
    for name, table in result["tables"].items():
        lines.append(_row(name, {loop: table[loop]["measured"] for loop in LOOPS}))
    lines.append(_row("paper", result["paper"]))
    lines += ["", "Which term makes each entry (share of the baseline: alone / removed)"]
    for loop in LOOPS:
        for f in POSE_FIELDS:
            a = result["attribution"][loop][f]
            t = a["term"]
            lines.append(
                f"  {loop:6} {_SHORT[f]:7} {t:20} {100 * a['alone'][t]:6.0f} % / "
                f"{100 * a['without'][t]:4.0f} %"
            )
    lines += ["", "Sized to the paper's numbers:"]
    for term in TERMS:
        sized = result["terms"][term.name]["sized_to"] or "nothing of the paper's"
        lines.append(f"  {term.name:20} {sized}")
    return "\n".join(lines)
