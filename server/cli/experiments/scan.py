"""``microstage experiment scan``: a scan path verified, then followed on the simulated stage.

On the virtual clock (``sim.experiments.scan``): the path is checked against every limit
(``sim.scan.verify``) and refused in words if it breaks one; otherwise a fresh simulated
stage streams it through the control law and the tracking error is reported per line
and direction (``summary`` and ``lines``, the keys of ``GET /api/scans/{id}``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from server.cli.experiments import help_for
from server.cli.plotting import new_figure
from sim import paper
from sim.experiments.scan import ScanResult, run_scan
from sim.scan import PATTERNS, ScanSpec, TablePoint, parse_points, verify
from sim.workspace import DEFAULT_STROKE

NAME = "scan"
HELP = help_for(NAME)
_MID = 0.5 * (DEFAULT_STROKE.min_um + DEFAULT_STROKE.max_um)
# The middle of the stroke through eq. 5: the pose with the most room in every direction.
_CENTRE = paper.JACOBIAN_EXPERIMENTAL @ np.full(3, _MID)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add = parser.add_argument
    add("--pattern", choices=PATTERNS, default="raster", help="default raster")
    add("--size-um", type=float, nargs=2, default=(10.0, 10.0), metavar=("W", "H"),
        help="frame: width along the lines, height across (default 10 10)")  # fmt: skip
    add("--center-um", type=float, nargs=2, metavar=("X", "Y"),
        default=(float(_CENTRE[0]), float(_CENTRE[1])),
        help=f"frame centre (default: mid-stroke, {_CENTRE[0]:.3f} {_CENTRE[1]:.3f})")  # fmt: skip
    add("--gamma-urad", type=float, default=float(_CENTRE[2]),
        help=f"γ held (default mid-stroke, {_CENTRE[2]:.1f})")  # fmt: skip
    add("--gamma-span-urad", type=float, default=0.0, help="γ programmed across the height")
    add("--rotation-deg", type=float, default=0.0, help="frame rotation from x")
    add("--lines", type=int, default=100, help="default 100")
    add("--points-per-line", type=int, default=100, help="pixels per line (default 100)")
    timing = parser.add_mutually_exclusive_group()
    timing.add_argument("--line-rate-hz", type=float, help="lines per second (default 10)")
    timing.add_argument("--pixel-time-s", type=float, help="instead of --line-rate-hz")
    add("--data-fraction", type=float, default=0.8, help="share of a line at constant speed")
    add("--forward-data", action=argparse.BooleanOptionalAction, default=True)
    add("--backward-data", action=argparse.BooleanOptionalAction, default=None,
        help="record backward passes (raster: trace and retrace; default per pattern)")  # fmt: skip
    add("--points", metavar="FILE", help="a CSV or JSON table of points (pattern points)")
    add("--loop", choices=("open", "closed"), default="closed", help="default closed")
    add("--feedforward", action=argparse.BooleanOptionalAction, default=False,
        help="invert the servo's lag (r + m1 v + m2 a)")  # fmt: skip
    add("--seed", type=int, default=1, help="noise seed (default 1)")
    add("--verify-only", action="store_true", help="check the path, do not run it")
    add("--force", action="store_true", help="run a path verification refuses (to see why)")
    add("--plot", metavar="FILE.png", help="draw the scan and its tracking error to a PNG")


def _spec(args: argparse.Namespace) -> ScanSpec:
    points: tuple[TablePoint, ...] = ()
    if args.points is not None:
        if args.pattern != "points":
            raise ValueError("--points is for --pattern points")
        points = parse_points(Path(args.points).read_text(encoding="utf-8"))
    elif args.pattern == "points":
        raise ValueError("--pattern points needs --points FILE")
    rate = args.line_rate_hz
    if rate is None and args.pixel_time_s is None:
        rate = 10.0
    return ScanSpec(
        args.pattern, tuple(args.center_um), args.gamma_urad, tuple(args.size_um),
        args.rotation_deg, args.gamma_span_urad, args.lines, args.points_per_line, rate,
        args.pixel_time_s, args.forward_data, args.backward_data, args.data_fraction, points,
    )  # fmt: skip


def run(args: argparse.Namespace) -> dict[str, Any]:
    spec = _spec(args)
    if args.verify_only:
        v = verify(spec, 1000.0, feedforward=args.feedforward)
        return {"spec": spec.to_dict(), "verification": v.to_dict()}
    start = time.perf_counter()
    result = run_scan(spec, args.loop, args.feedforward, args.seed, check=not args.force)
    out = result.to_dict()
    out["wall_s"] = time.perf_counter() - start
    if args.plot:
        out["plot"] = str(plot_scan(result, args.plot))
    return out


def _verdict(v: dict[str, Any]) -> list[str]:
    w = v["worst"]
    where = w["where"]
    lines = [
        f"verification: {'ok' if v['ok'] else 'REFUSED'}; worst {w['quantity']} of "
        f"{w['element']}: {w['value']:.4g} {w['unit']} ({100 * w['ratio']:.0f} % of its limit) "
        f"in the {where['kind']} of line {where['line']} at {where['t_s']:.3f} s"
    ]
    lines += [f"  {x['message']}" for x in v["violations"]]
    if not v["ok"] and v["time_scale"] is not None:
        lines.append(f"  the path fits {v['time_scale']:g} times slower")
    return lines


def _nm(v: float | None) -> str:
    return f"{'—':>8}" if v is None else f"{1e3 * v:8.1f}"


def render(result: dict[str, Any]) -> str:
    s = result["spec"]
    head = (
        f"Scan: {s['pattern']} {s['size_um'][0]:g} × {s['size_um'][1]:g} µm at "
        f"({s['center_um'][0]:.3f}, {s['center_um'][1]:.3f}) µm, γ {s['gamma_urad']:.1f} µrad, "
        f"{s['lines']} lines"
    )
    if "summary" not in result:  # --verify-only
        return "\n".join([head, *_verdict(result["verification"])])
    sm = result["summary"]
    ff = "with" if result["feedforward"] else "without"
    out = [
        f"{head}, {result['loop']} loop {ff} feed-forward ({result['duration_s']:.2f} s "
        f"simulated in {result['wall_s']:.2f} s)",
        *_verdict(result["verification"]),
        "tracking error, nm (in-plane; data samples only, turnarounds excluded):",
        f"{'line':>6}{'dir':>10}{'rms true':>10}{'peak true':>10}{'rms meas':>10}{'peak meas':>10}",
    ]
    for m in result["lines"]:
        out.append(
            f"{m['line']:6d}{m['direction'] or '':>10}{_nm(m['rms_true_um']):>10}"
            f"{_nm(m['peak_true_um']):>10}{_nm(m['rms_measured_um']):>10}"
            f"{_nm(m['peak_measured_um']):>10}"
        )
    out.append(
        f"{'all':>6}{'':>10}{_nm(sm['rms_true_um']):>10}{_nm(sm['peak_true_um']):>10}"
        f"{_nm(sm['rms_measured_um']):>10}{_nm(sm['peak_measured_um']):>10}"
    )
    out.append(
        f"worst line RMS: true {_nm(sm['max_line_rms_true_um']).strip()} nm, measured "
        f"{_nm(sm['max_line_rms_measured_um']).strip()} nm (target: ≤ 20 nm true per line); "
        f"γ rms true {sm['rms_true_gamma_urad']:.3f} µrad"
    )
    if "plot" in result:
        out.append(f"figure: {result['plot']}")
    return "\n".join(out)


def plot_scan(result: ScanResult, path: str | Path) -> Path:
    """The frame commanded and as the stage went, each line's RMS error, the worst line."""
    out = Path(path)
    rec, m = result.record, result.metrics
    tr = rec.trajectory
    fig = new_figure(12.0, 4.2)
    ax_path, ax_lines, ax_worst = fig.subplots(1, 3)
    ax_path.plot(tr.position[:, 0], tr.position[:, 1], lw=0.6, color="0.6", label="commanded")
    data = tr.data_mask()
    ax_path.plot(rec.true[data, 0], rec.true[data, 1], ",", color="tab:blue", label="true (data)")
    ax_path.set(xlabel="x (µm)", ylabel="y (µm)", aspect="equal", title="path")
    ax_path.legend(fontsize=7, loc="upper right")
    idx = [x.line for x in m.lines]
    for which, style in (("measured", "."), ("true", "o")):
        vals = [getattr(x, which) for x in m.lines]
        if all(v is not None for v in vals):
            ax_lines.plot(idx, [1e3 * v.rms_um for v in vals], style, ms=3, label=which)
    ax_lines.axhline(20.0, color="k", ls="--", lw=0.8, label="20 nm")
    ax_lines.set(xlabel="line", ylabel="RMS tracking error (nm)", title="per line")
    ax_lines.legend(fontsize=7)
    w = m.worst
    sel = (tr.t_s >= w.t_start_s) & (tr.t_s <= w.t_stop_s) & data
    t_ms = 1e3 * (tr.t_s[sel] - w.t_start_s)
    for k, name in enumerate(("x", "y")):
        ax_worst.plot(t_ms, 1e3 * (rec.true[sel, k] - tr.position[sel, k]), lw=1.0,
                      label=f"true {name}")  # fmt: skip
        ax_worst.plot(t_ms, 1e3 * (rec.measured[sel, k] - tr.position[sel, k]), lw=0.4,
                      alpha=0.5, label=f"measured {name}")  # fmt: skip
    ax_worst.set(xlabel="time in the line (ms)", ylabel="error (nm)",
                 title=f"worst line: {w.line} {w.direction or ''}")  # fmt: skip
    ax_worst.legend(fontsize=7)
    ff = "with" if result.feedforward else "without"
    s = result.spec
    fig.suptitle(f"{s.pattern} {s.size_um[0]:g} × {s.size_um[1]:g} µm, {s.lines} lines, "
                 f"{result.loop} loop {ff} feed-forward")  # fmt: skip
    fig.savefig(out, dpi=110)
    return out
