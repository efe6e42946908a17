"""``microstage experiment calibrate``: fit a kinematic model and validate it held out.

On the simulated stage (default) it visits a design (``--design sweeps|random``), then
held-out random points, fits ``--model linear|quadratic`` and runs Table III's open loop
with eq. 5 and with the fit. With ``--from FILE`` it fits recorded pairs instead (CSV or
a run's HDF5 trace, see ``server.cli.calibration_data``), holding out ``--holdout-from``
or a random ``--holdout-fraction`` of the rows. ``--save-model`` writes the model JSON
the console imports.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from server.cli.experiments import help_for
from server.cli.stage_session import add_stage_arguments, live, sessions
from server.stage_process.backends import registry as backends
from sim import paper
from sim.calibration import DESIGNS, calibrate, split
from sim.engine import run_calibration
from sim.experiments.calibrate import RunSettings, calibration_experiment
from sim.models import MODEL_KINDS
from sim.types import POSE_FIELDS

NAME = "calibrate"
HELP = help_for(NAME)

_DOF = {"x_um": "x (µm)", "y_um": "y (µm)", "gamma_urad": "γ (µrad)"}
_ROWS = ("x", "y", "γ")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_stage_arguments(parser)
    parser.add_argument("--design", choices=DESIGNS, default="sweeps", help="default sweeps")
    parser.add_argument("--model", choices=MODEL_KINDS, default="linear", help="default linear")
    parser.add_argument("--seed", type=int, default=1, help="stage noise, design, points")
    parser.add_argument("--n-design", type=int, default=60, help="random design points")
    parser.add_argument("--step-um", type=float, default=1.0, help="sweep step, µm (default 1)")
    parser.add_argument("--repeats", type=int, default=2, help="sweep cycles (default 2)")
    parser.add_argument("--readings", type=int, default=20, help="readings averaged per point")
    parser.add_argument("--n-holdout", type=int, default=40, help="held-out points (default 40)")
    parser.add_argument("--n", type=int, default=11, help="Table III open-loop points")
    parser.add_argument("--from", dest="from_file", metavar="FILE", help="fit recorded data")
    parser.add_argument("--group", help="HDF5 group holding the columns (default: the one)")
    parser.add_argument("--holdout-from", metavar="FILE", help="held-out data for --from")
    parser.add_argument(
        "--holdout-fraction", type=float, default=0.25, help="rows held out of --from FILE"
    )
    parser.add_argument("--save-model", metavar="FILE", help="write the fitted model as JSON")


def _check(args: argparse.Namespace) -> None:
    if args.readings < 1 or args.n < 1 or args.n_holdout < 1:
        raise ValueError("--readings, --n and --n-holdout must be at least 1")
    if not 0 < args.step_um <= 10:
        raise ValueError("--step-um must be in (0, 10]")
    if args.holdout_from and not args.from_file:
        raise ValueError("--holdout-from needs --from")


def _from_file(args: argparse.Namespace) -> dict[str, Any]:
    from server.cli.calibration_data import load_pairs  # h5py: only when reading a file

    l_um, pose = load_pairs(args.from_file, args.group)
    if args.holdout_from:
        l_fit, pose_fit = l_um, pose
        l_out, pose_out = load_pairs(args.holdout_from, args.group)
    else:
        i_fit, i_out = split(len(l_um), args.holdout_fraction, args.seed)
        l_fit, pose_fit, l_out, pose_out = l_um[i_fit], pose[i_fit], l_um[i_out], pose[i_out]
    cal = calibrate(l_fit, pose_fit, l_out, pose_out, args.model)
    return {
        "source": "file",
        "file": str(args.from_file),
        "holdout": str(args.holdout_from) if args.holdout_from else args.holdout_fraction,
        **cal.to_dict(),
        "paper_jacobian": paper.JACOBIAN_EXPERIMENTAL.tolist(),
    }


def _on_stage(args: argparse.Namespace, settings: RunSettings) -> dict[str, Any]:
    """On the simulator (with Table III's open loop) or a GCS stage (the fit only)."""
    with sessions(args) as factory:
        if factory is None:
            return calibration_experiment(settings, n_table3=args.n).to_dict()
        cal = run_calibration(factory(), settings)
    return {
        "source": args.stage,
        "options": backends.options_from_args(args, args.stage),
        "design": settings.design,
        "seed": settings.seed,
        **cal.to_dict(),
        "paper_jacobian": paper.JACOBIAN_EXPERIMENTAL.tolist(),
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    _check(args)
    if args.from_file and live(args):
        raise ValueError("--from fits a file: it takes no --stage")
    if args.from_file:
        out = _from_file(args)
    else:
        settings = RunSettings(
            design=args.design,
            model=args.model,
            seed=args.seed,
            n_random=args.n_design,
            step_um=args.step_um,
            repeats=args.repeats,
            readings=args.readings,
            n_holdout=args.n_holdout,
        )
        out = _on_stage(args, settings)
    if args.save_model:
        Path(args.save_model).write_text(json.dumps(out["fit"]["model"], indent=2) + "\n")
    return out


def _block(terms: list[str], coef: list[list[float]], se: list[list[float]]) -> list[str]:
    lines = [f"{'':8}" + "".join(f"{t:>13}{'':10}" for t in terms)]
    for r, dof in enumerate(_ROWS):
        cells = "".join(f"  {c:11.4g} ± {s:<7.2g}" for c, s in zip(coef[r], se[r], strict=True))
        lines.append(f"{dof:8}{cells}")
        if len(terms) == 3:  # the linear part: eq. 5 beneath each row
            eq5 = paper.JACOBIAN_EXPERIMENTAL[r]
            lines.append(f"{'  eq. 5':8}" + "".join(f"  {v:11.4g}{'':9}" for v in eq5))
    return lines


def _coefficients(fit: dict[str, Any]) -> list[str]:
    """Coefficients ± standard error: the linear part beside eq. 5, then the products."""
    terms, coef, se = fit["terms"], fit["coefficients"], fit["stderr"]
    lines = _block(terms[:3], [c[:3] for c in coef], [s[:3] for s in se])
    if len(terms) > 3:
        lines += ["", "quadratic terms (per µm²)"]
        lines += _block(terms[3:], [c[3:] for c in coef], [s[3:] for s in se])
    return lines


def _pose_table(title: str, rows: dict[str, dict[str, float]]) -> list[str]:
    lines = ["", title, f"{'':22}" + "".join(f"{_DOF[f]:>12}" for f in POSE_FIELDS)]
    for label, e in rows.items():
        lines.append(f"{label:22}" + "".join(f"{e[f]:12.4f}" for f in POSE_FIELDS))
    return lines


def render(result: dict[str, Any]) -> str:
    fit = result["fit"]
    where = (
        result["file"]
        if result["source"] == "file"
        else f"{result['design']} design, {result['source']}"
    )
    lines = [f"{fit['model']['kind']} model fitted to {fit['n_points']} points ({where})", ""]
    lines += _coefficients(fit)
    rms = fit["residual_rms"]
    lines.append("residual rms: " + ", ".join(f"{_DOF[f]} {rms[f]:.4f}" for f in POSE_FIELDS))
    v = result["validation"]
    lines += _pose_table(
        f"Held-out open-loop mean |error| ({result['n_holdout']} points)",
        {"eq. 5": v["eq5"], "identified": v["identified"]},
    )
    ratio = {f: v["identified"][f] / v["eq5"][f] for f in POSE_FIELDS if v["eq5"][f] > 0}
    lines.append(
        f"{'identified / eq. 5':22}" + "".join(f"{ratio.get(f, np.nan):12.3f}" for f in POSE_FIELDS)
    )
    if "open_loop" in result:
        ol = result["open_loop"]
        n = ol["eq5"]["n_points"]
        lines += _pose_table(
            f"Table III open loop, {n} random points, one probe reading each",
            {
                "eq. 5": ol["eq5"]["mean_abs_error"],
                "identified": ol["identified"]["mean_abs_error"],
                "identified (true)": ol["identified"]["mean_true_abs_error"],
                "paper": result["paper_open_loop"],
            },
        )
    return "\n".join(line.rstrip() for line in lines)
