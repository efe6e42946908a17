"""Figure 7 and Table II as pictures: the random points' desired and reached poses.

The errors (0.01…0.3 µm) are invisible on the ±14 µm workspace, so the left panel draws
each point's error vector magnified; the right panel gives |Δγ| per point on a log scale,
open beside closed loop, as Table II lists them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from server.cli.plotting import LOOP_COLOURS, new_figure

ERROR_MAGNIFICATION = 20.0


def plot_points(result: dict[str, Any], path: str | Path) -> Path:
    """Draw a random-points result dict (``sim.experiments.random_points``) to ``path``."""
    out = Path(path)
    fig = new_figure(11.0, 5.0)
    ax_xy, ax_g = fig.subplots(1, 2, width_ratios=(1.2, 1.0))
    loops: dict[str, Any] = result["loops"]
    first = next(iter(loops.values()))["points"]
    ax_xy.scatter(
        [p["desired"]["x_um"] for p in first],
        [p["desired"]["y_um"] for p in first],
        s=40,
        facecolors="none",
        edgecolors="k",
        label="desired",
        zorder=3,
    )
    for i, p in enumerate(first, start=1):
        ax_xy.annotate(
            str(i),
            (p["desired"]["x_um"], p["desired"]["y_um"]),
            fontsize=7,
            xytext=(4, 4),
            textcoords="offset points",
        )
    k = ERROR_MAGNIFICATION
    width = 0.8 / max(len(loops), 1)
    for j, (mode, loop) in enumerate(loops.items()):
        colour = LOOP_COLOURS.get(mode, "k")
        pts = loop["points"]
        for p in pts:
            d, m = p["desired"], p["measured"]
            ax_xy.plot(
                [d["x_um"], d["x_um"] + k * (m["x_um"] - d["x_um"])],
                [d["y_um"], d["y_um"] + k * (m["y_um"] - d["y_um"])],
                color=colour,
                lw=1.6,
            )
        ax_xy.plot([], [], color=colour, lw=1.6, label=f"{mode} loop: error ×{k:g}")
        idx = [i + 1 + (j - (len(loops) - 1) / 2) * width for i in range(len(pts))]
        errs = [max(p["abs_error"]["gamma_urad"], 1e-3) for p in pts]
        mean = loop["mean_abs_error"]["gamma_urad"]
        ax_g.bar(idx, errs, width=width, color=colour, label=f"{mode} loop (mean {mean:.2f})")
    ax_xy.set_xlabel("x (µm)")
    ax_xy.set_ylabel("y (µm)")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.grid(alpha=0.3)
    ax_xy.legend(fontsize=8, loc="best")
    ax_xy.set_title("Figure 7: desired points and measured errors")
    ax_g.set_yscale("log")
    ax_g.set_xlabel("point")
    ax_g.set_ylabel("|Δγ| measured (µrad)")
    ax_g.set_xticks(range(1, len(first) + 1))
    ax_g.grid(alpha=0.3, axis="y")
    ax_g.legend(fontsize=8)
    ax_g.set_title("Table II: orientation error per point")
    fig.suptitle(f"Random points on the simulated stage: n = {result['n']}, seed {result['seed']}")
    fig.savefig(out, dpi=110)
    return out
