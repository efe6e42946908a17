"""``microstage experiment bode``: the inner servo loop's frequency response over the
flexure modes, with and without the notch (from the plant's linearisation)."""

from __future__ import annotations

import argparse
from typing import Any

from server.cli.experiments import help_for
from sim.experiments.bode import bode
from sim.types import POSE_FIELDS

NAME = "bode"
HELP = help_for(NAME)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--f-min-hz", type=float, default=10.0, help="default 10 Hz")
    parser.add_argument(
        "--f-max-hz", type=float, default=4990.0, help="default 4990 Hz (Nyquist: 5 kHz)"
    )
    parser.add_argument("--n", type=int, default=600, help="log-spaced frequencies (600)")
    parser.add_argument(
        "--no-check", action="store_true",
        help="skip the check of the linearisation against the simulated plant",
    )  # fmt: skip
    parser.add_argument("--plot", metavar="FILE.png", help="draw the Bode plot to a PNG")


def run(args: argparse.Namespace) -> dict[str, Any]:
    out = bode(args.f_min_hz, args.f_max_hz, args.n, check=not args.no_check).to_dict()
    if args.plot:
        from server.cli.plot_bode import plot_bode  # matplotlib: optional and slow to import

        out["plot"] = str(plot_bode(out, args.plot))
    return out


def _hz(v: float | None) -> str:
    return "—" if v is None else f"{v:.0f}"


def render(result: dict[str, Any]) -> str:
    modes = ", ".join(f"{m:.0f}" for m in result["modes_hz"])
    lines = [
        f"Inner servo loop, target → pose (per DOF, a target J⁻¹·e_dof); modes {modes} Hz",
        f"{'servo':36}{'stable':>7}{'|pole|':>8}{'gain margin':>12}"
        f"{'-3 dB Hz x/y/γ':>17}{'peak dB x/y/γ over modes':>28}",
    ]
    for c in result["curves"]:
        bw = "/".join(_hz(c["bandwidth_hz"][f]) for f in POSE_FIELDS)
        peak = "/".join(f"{c['peak_db_over_modes'][f]:+.1f}" for f in POSE_FIELDS)
        lines.append(
            f"{c['label']:36}{'yes' if c['stable'] else 'NO':>7}{c['pole_radius']:8.4f}"
            f"{c['gain_margin']:11.2f}x{bw:>17}{peak:>28}"
        )
    if result["check"]:
        lines.append(
            f"Check, {result['curves'][0]['label']}, x: the simulated plant (noise off, "
            "0.02 µm sine about 5 µm) against the linearisation"
        )
        lines.append(
            f"{'f Hz':>8}{'kernel dB':>11}{'linear dB':>11}{'kernel °':>10}{'linear °':>10}"
        )
        for p in result["check"]:
            lines.append(
                f"{p['f_hz']:8.0f}{p['kernel_db']:11.2f}{p['linear_db']:11.2f}"
                f"{p['kernel_deg']:10.1f}{p['linear_deg']:10.1f}"
            )
    lines.append(
        "Linearised: amplifier without slew or clip, hysteresis operators held (d·w_lin "
        "V/µm), no gauge curve; gain margin: factor on the loop gain to instability."
    )
    if "plot" in result:
        lines.append(f"figure: {result['plot']}")
    return "\n".join(lines)
