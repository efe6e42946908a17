"""``microstage experiment calibrate``: identify the Jacobian on the simulated stage."""

from __future__ import annotations

import argparse
from typing import Any

from sim.experiments.calibrate import COMPARED, calibration_experiment
from sim.types import POSE_FIELDS

NAME = "calibrate"
HELP = "sweep each PZT, fit the Jacobian by least squares, compare open-loop accuracy"

_ROWS = ("x (µm/µm)", "y (µm/µm)", "γ (µrad/µm)")
_LABELS = {
    "theoretical": "eq. 3 (theory)",
    "paper_experimental": "eq. 5 (paper)",
    "identified": "identified here",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=1, help="stage noise and points (default 1)")
    parser.add_argument("--n", type=int, default=11, help="random points for the comparison")
    parser.add_argument("--step-um", type=float, default=1.0, help="sweep step, µm (default 1)")
    parser.add_argument(
        "--readings", type=int, default=20, help="probe readings averaged per step (default 20)"
    )


def run(args: argparse.Namespace) -> dict[str, Any]:
    if args.n < 1 or args.readings < 1:
        raise ValueError("--n and --readings must be at least 1")
    if not 0 < args.step_um <= 10:
        raise ValueError("--step-um must be in (0, 10]")
    return calibration_experiment(args.seed, args.n, args.step_um, args.readings).to_dict()


def render(result: dict[str, Any]) -> str:
    lines = ["Jacobian identified from PZT sweeps (± standard error) beside eq. 5", ""]
    head = f"{'':14}" + "".join(f"{'PZT' + str(i + 1) + ' ours':>22}{'eq. 5':>9}" for i in range(3))
    lines.append(head)
    for r, label in enumerate(_ROWS):
        cells = ""
        for c in range(3):
            ours = f"{result['jacobian'][r][c]:.4f} ± {result['stderr'][r][c]:.4f}"
            cells += f"{ours:>22}{result['paper_jacobian'][r][c]:9.4f}"
        lines.append(f"{label:14}{cells}")
    lines += ["", "End-effector open loop, mean |error| at random points, by Jacobian used"]
    lines.append(f"{'Jacobian':18}{'x (µm)':>10}{'y (µm)':>10}{'γ (µrad)':>10}")
    errs = result["open_loop_mean_abs_error"]
    for name in COMPARED:
        e = errs[name]
        lines.append(f"{_LABELS[name]:18}" + "".join(f"{e[f]:10.3f}" for f in POSE_FIELDS))
    return "\n".join(lines)
