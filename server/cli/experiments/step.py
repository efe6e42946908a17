"""``microstage experiment step``: time response to a PZT step or a pose step."""

from __future__ import annotations

import argparse
from typing import Any

from server.cli.experiments import help_for
from server.cli.plot_step import plot_step
from server.cli.stage_session import add_stage_arguments, sessions
from sim.controller import LoopMode
from sim.experiments.step import pzt_step_pose, step
from sim.types import POSE_FIELDS, Pose

NAME = "step"
HELP = help_for(NAME)

_LOOPS: dict[str, tuple[LoopMode, ...]] = {
    "open": ("open",),
    "closed": ("closed",),
    "both": ("open", "closed"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_stage_arguments(parser)
    parser.add_argument("--pzt", type=int, choices=(1, 2, 3), help="step this PZT alone")
    parser.add_argument("--um", type=float, help="to this extension, µm (with --pzt)")
    parser.add_argument("--x-um", type=float, help="pose step: x, µm")
    parser.add_argument("--y-um", type=float, help="pose step: y, µm")
    parser.add_argument("--gamma-urad", type=float, help="pose step: γ, µrad")
    parser.add_argument(
        "--from", dest="start", type=float, nargs=3, metavar=("X_UM", "Y_UM", "GAMMA_URAD"),
        help="start settled at this pose instead of rest",
    )  # fmt: skip
    parser.add_argument("--loop", choices=tuple(_LOOPS), default="both", help="default both")
    parser.add_argument("--duration-s", type=float, default=0.3, help="recorded time, s")
    parser.add_argument("--seed", type=int, default=1, help="noise seed (default 1)")
    parser.add_argument("--plot", metavar="FILE.png", help="draw the response to a PNG")


def _desired(args: argparse.Namespace) -> Pose:
    pose_given = [v is not None for v in (args.x_um, args.y_um, args.gamma_urad)]
    if args.pzt is not None:
        if any(pose_given):
            raise ValueError("give either --pzt/--um or a pose step, not both")
        if args.um is None:
            raise ValueError("--pzt needs --um")
        return pzt_step_pose(args.pzt, args.um)
    if args.um is not None:
        raise ValueError("--um needs --pzt")
    if not any(pose_given):
        raise ValueError("give --pzt N --um U, or any of --x-um, --y-um, --gamma-urad")
    return Pose(args.x_um or 0.0, args.y_um or 0.0, args.gamma_urad or 0.0)


def run(args: argparse.Namespace) -> dict[str, Any]:
    if not 0 < args.duration_s <= 10:
        raise ValueError("--duration-s must be in (0, 10]")
    start = None if args.start is None else Pose(*args.start)
    with sessions(args) as factory:
        result = step(
            _desired(args), _LOOPS[args.loop], args.duration_s, args.seed, args.pzt, args.um,
            start, sessions=factory,
        )  # fmt: skip
    out = result.to_dict()
    if args.stage != "sim":  # the simulator's keys stay as they were
        out["stage"] = args.stage
    if args.plot:
        out["plot"] = str(plot_step(out, args.plot))
    return out


def render(result: dict[str, Any]) -> str:
    d = result["desired"]
    what = f"PZT{result['pzt']} to {result['um']:g} µm, " if result["pzt"] is not None else ""
    s = result.get("start")
    origin = "rest" if s is None else f"({s['x_um']:g}, {s['y_um']:g}, {s['gamma_urad']:g})"
    lines = [
        f"Step from {origin}: {what}desired x {d['x_um']:.3f} µm, y {d['y_um']:.3f} µm, "
        f"γ {d['gamma_urad']:.2f} µrad ({result['duration_s']:g} s recorded)",
        f"{'loop':8}{'DOF':12}{'settling ms':>13}{'overshoot %':>13}{'final error':>14}",
    ]
    for mode, loop in result["loops"].items():
        for f in POSE_FIELDS:
            lines.append(
                f"{mode:8}{f:12}{1e3 * loop['settling_s'][f]:13.1f}"
                f"{loop['overshoot_percent'][f]:13.1f}{loop['final_error'][f]:14.4f}"
            )
        ont = loop["on_target_s"]
        lines.append(f"{'':8}on target from {'never' if ont is None else f'{1e3 * ont:.0f} ms'}")
    lines.append(
        "Settling: 2 % band of the step (or the on-target tolerance) around the final value; "
        "overshoot: past the final value, % of the commanded step (0 for DOFs not commanded); "
        "traces sampled every servo period."
    )
    if "plot" in result:
        lines.append(f"figure: {result['plot']}")
    return "\n".join(lines)
