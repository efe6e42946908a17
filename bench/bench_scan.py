"""Tracking error of a 10 µm × 10 µm raster against line rate, open and closed loop, each with
and without the feed-forward, on the simulated stage (virtual clock); then the target
(100 lines at 10 lines/s, closed loop with feed-forward: ≤ 20 nm true RMS on every line)
over several noise seeds. Writes the curve to docs/scanning_tracking.png.

Every path is verified first; one the verification refuses is still run (``check=False``)
so the curve shows what it would do, and its row says so with the time scale that fits.

    .venv/bin/python bench/bench_scan.py [--lines 100] [--seeds 1 2 3 4 5] [--plot FILE]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from server.cli.plotting import LOOP_COLOURS, new_figure
from sim import paper
from sim.controller import LoopMode
from sim.experiments.scan import ScanResult, run_scan
from sim.scan import ScanSpec

RATES_HZ = (1.0, 3.0, 10.0, 30.0, 100.0)
MID = paper.JACOBIAN_EXPERIMENTAL @ np.full(3, 5.0)  # the middle of the stroke
CASES: tuple[tuple[LoopMode, bool], ...] = (
    ("open", False), ("open", True), ("closed", False), ("closed", True),
)  # fmt: skip
DOCS = Path(__file__).resolve().parent.parent / "docs"


def raster(lines: int, rate_hz: float) -> ScanSpec:
    return ScanSpec("raster", (float(MID[0]), float(MID[1])), float(MID[2]), (10.0, 10.0),
                    lines=lines, line_rate_hz=rate_hz)  # fmt: skip


def row(r: ScanResult) -> dict[str, Any]:
    m, v = r.metrics, r.verification
    lines_true = [x.true.rms_um for x in m.lines if x.true is not None]
    return {
        "rms_true_nm": 1e3 * m.true.rms_um if m.true is not None else None,
        "rms_measured_nm": 1e3 * m.measured.rms_um,
        "max_line_rms_true_nm": 1e3 * max(lines_true),
        "median_line_rms_true_nm": 1e3 * float(np.median(lines_true)),
        "rms_true_gamma_urad": m.true.rms_gamma_urad if m.true is not None else None,
        "verified": v.ok,
        "time_scale": v.time_scale,
        "refused_by": sorted({x.limit for x in v.violations}),
    }


def curve(lines: int) -> dict[tuple[str, bool], list[dict[str, Any]]]:
    out: dict[tuple[str, bool], list[dict[str, Any]]] = {}
    print(f"raster 10 × 10 µm, {lines} lines, true and measured RMS over all data samples (nm)")
    print(f"{'loop':7}{'ff':>4}{'lines/s':>9}{'true':>9}{'meas':>9}{'max line':>10}"
          f"{'γ µrad':>9}  verification")  # fmt: skip
    for loop, ff in CASES:
        for rate in RATES_HZ:
            t0 = time.perf_counter()
            r = run_scan(raster(lines, rate), loop, ff, seed=1, check=False)
            d = row(r)
            d["wall_s"] = time.perf_counter() - t0
            out.setdefault((loop, ff), []).append(d)
            verdict = "ok" if d["verified"] else (
                f"refused ({', '.join(d['refused_by'])}; fits ×{d['time_scale']:g})"
            )  # fmt: skip
            print(f"{loop:7}{'yes' if ff else 'no':>4}{rate:9g}{d['rms_true_nm']:9.1f}"
                  f"{d['rms_measured_nm']:9.1f}{d['max_line_rms_true_nm']:10.1f}"
                  f"{d['rms_true_gamma_urad']:9.3f}  {verdict}", flush=True)  # fmt: skip
    return out


def target(lines: int, seeds: list[int]) -> list[dict[str, Any]]:
    print(f"target: {lines} lines at 10 lines/s, closed loop with feed-forward, per seed (nm)")
    rows = []
    for seed in seeds:
        d = row(run_scan(raster(lines, 10.0), "closed", True, seed=seed))
        rows.append(d)
        ok = "met" if d["max_line_rms_true_nm"] <= 20.0 else "MISSED"
        print(f"  seed {seed}: worst line {d['max_line_rms_true_nm']:.1f}, median line "
              f"{d['median_line_rms_true_nm']:.1f}, all {d['rms_true_nm']:.1f}, measured "
              f"{d['rms_measured_nm']:.1f}: ≤ 20 nm {ok}", flush=True)  # fmt: skip
    return rows


def plot(rows: dict[tuple[str, bool], list[dict[str, Any]]], lines: int, path: Path) -> Path:
    fig = new_figure(9.0, 4.5)
    ax_true, ax_meas = fig.subplots(1, 2, sharey=True)
    for (loop, ff), ds in rows.items():
        style = "-o" if ff else "--s"
        label = f"{loop} loop, {'with' if ff else 'no'} feed-forward"
        for ax, key in ((ax_true, "rms_true_nm"), (ax_meas, "rms_measured_nm")):
            ax.plot(RATES_HZ, [d[key] for d in ds], style, color=LOOP_COLOURS[loop], ms=4,
                    label=label)  # fmt: skip
            bad = [(r, d[key]) for r, d in zip(RATES_HZ, ds, strict=True) if not d["verified"]]
            if bad:
                ax.plot(*zip(*bad, strict=True), "x", color="k", ms=7)
    for ax, what in ((ax_true, "true"), (ax_meas, "measured by the probes")):
        ax.set(xscale="log", yscale="log", xlabel="line rate (lines/s)", title=what)
        ax.axhline(20.0, color="k", lw=0.7, ls=":")
        ax.grid(alpha=0.3, which="both")
    ax_true.set_ylabel("RMS tracking error over the lines (nm)")
    ax_meas.legend(fontsize=7, loc="upper left")
    fig.suptitle(f"Raster 10 × 10 µm, {lines} lines, simulated stage; × refused at verify, "
                 "run anyway; dotted: 20 nm")  # fmt: skip
    fig.savefig(path, dpi=110)
    return path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--lines", type=int, default=100)
    p.add_argument("--seeds", type=int, nargs="*", default=[1, 2, 3, 4, 5])
    p.add_argument("--plot", type=Path, default=DOCS / "scanning_tracking.png")
    args = p.parse_args()
    start = time.perf_counter()
    rows = curve(args.lines)
    target(args.lines, args.seeds)
    print(f"figure: {plot(rows, args.lines, args.plot)}  ({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
