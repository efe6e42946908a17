"""``microstage experiment step``: time response to a PZT step or a pose step."""

from __future__ import annotations

import argparse
from typing import Any

from server.cli.experiments import help_for
from server.cli.plot_step import plot_step
from server.cli.stage_session import add_stage_arguments, live, sessions
from sim.controller import LoopMode
from sim.experiments.step import pzt_step_pose, step
from sim.plant import PlantParams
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
    parser.add_argument(
        "--no-noise", action="store_true",
        help="simulated plant without probe and gauge noise: the controller's own response",
    )  # fmt: skip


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
    if args.no_noise and live(args):
        raise ValueError("--no-noise needs the simulated stage (--stage sim)")
    params = (
        PlantParams(sensor_noise=(0.0, 0.0, 0.0), strain_noise_um=0.0) if args.no_noise else None
    )
    with sessions(args) as factory:
        result = step(
            _desired(args), _LOOPS[args.loop], args.duration_s, args.seed, args.pzt, args.um,
            start, sessions=factory, params=params,
        )  # fmt: skip
    out = result.to_dict()
    if live(args):  # the simulator's keys stay as they were
        out["stage"] = args.stage
    if args.no_noise:
        out["noise"] = False
    if args.plot:
        out["plot"] = str(plot_step(out, args.plot))
    return out


def _percent(loop: dict[str, Any], key: str, f: str) -> str:
    """A % column: the figure for a stepped DOF, a dash for one not stepped (0 % in JSON)."""
    return f"{loop[key][f]:9.1f}" if loop["stepped"][f] else f"{'—':>9}"


def render(result: dict[str, Any]) -> str:
    d = result["desired"]
    what = f"PZT{result['pzt']} to {result['um']:g} µm, " if result["pzt"] is not None else ""
    s = result.get("start")
    origin = "rest" if s is None else f"({s['x_um']:g}, {s['y_um']:g}, {s['gamma_urad']:g})"
    quiet = " on a plant without noise" if result.get("noise") is False else ""
    lines = [
        f"Step from {origin}: {what}desired x {d['x_um']:.3f} µm, y {d['y_um']:.3f} µm, "
        f"γ {d['gamma_urad']:.2f} µrad ({result['duration_s']:g} s recorded{quiet})",
        f"{'':20}{'':10}{'':13}{'overshoot %':>18}{'excursion':>12}",
        f"{'loop':8}{'DOF':12}{'step':>10}{'settling ms':>13}{'true':>9}{'measured':>9}"
        f"{'true':>12}{'final error':>13}",
    ]
    for mode, loop in result["loops"].items():
        for f in POSE_FIELDS:
            lines.append(
                f"{mode:8}{f:12}{loop['commanded_step'][f]:10.3f}"
                f"{1e3 * loop['settling_s'][f]:13.1f}"
                f"{_percent(loop, 'overshoot_percent', f)}"
                f"{_percent(loop, 'measured_overshoot_percent', f)}"
                f"{loop['overshoot'][f]:12.4f}{loop['final_error'][f]:13.4f}"
            )
        ont = loop["on_target_s"]
        lines.append(f"{'':8}on target from {'never' if ont is None else f'{1e3 * ont:.0f} ms'}")
    lines += [
        "Step: desired − the setpoint held before (a DOF whose step is within the on-target "
        "tolerance is not stepped). Settling: 2 % band of the step (or the tolerance) around "
        "the true final value (mean of the last 10 %).",
        "Overshoot: past the final value in the step's direction, % of the step, on the true "
        "pose and on the probe readings (their noise, 25 nm / 12 nm / 0.14 µrad a reading, "
        "floors it at ~3σ); — (0 % in JSON) for a DOF not stepped.",
        "Excursion (DOF units, true pose): that overshoot for a stepped DOF; for one not "
        "stepped, its peak deviation from its final value (cross-talk). Traces sampled every "
        "servo period.",
    ]
    if "plot" in result:
        lines.append(f"figure: {result['plot']}")
    return "\n".join(lines)
