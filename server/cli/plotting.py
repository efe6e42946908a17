"""Figures for the CLI, drawn with matplotlib's Agg canvas (the optional ``plot`` extra).

No pyplot: a bare ``Figure`` on an Agg canvas keeps no global state and needs no display.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

_MISSING = (
    "microstage: drawing a figure needs matplotlib; install the plot extra: "
    "pip install 'microstage-console[plot]'"
)
PANELS = (("x_um", "Δx (µm)"), ("y_um", "Δy (µm)"), ("gamma_urad", "Δγ (µrad)"))
LOOP_COLOURS = {"open": "tab:orange", "closed": "tab:blue"}


def new_figure(width_in: float, height_in: float) -> Any:
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise SystemExit(_MISSING) from None
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def plot_sweep(result: dict[str, Any], path: str | Path) -> Path:
    """Draw Figure 5 from a sweep result dict: x, y, γ against Δl, and each curve's offset.

    The fourth panel shows every curve minus the first (the non-linear model) in nm,
    because at full scale the models overlap to within a line width.
    """
    out = Path(path)
    fig = new_figure(10.0, 7.5)
    axes = fig.subplots(2, 2).ravel()
    ext = result["l_um"]
    pzt = result["pzt"]
    for ax, (key, label) in zip(axes[:3], PANELS, strict=True):
        for i, c in enumerate(result["curves"]):
            ax.plot(ext, c[key], marker="os^vD"[i % 5], ms=4, lw=1.2, label=c["label"])
        ax.set(xlabel=f"PZT{pzt} extension Δl{pzt} (µm)", ylabel=label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    ref = result["curves"][0]
    diff = axes[3]
    for c in result["curves"][1:]:
        for key, style in (("x_um", "-o"), ("y_um", "--s")):
            d_nm = [1e3 * (a - b) for a, b in zip(c[key], ref[key], strict=True)]
            diff.plot(ext, d_nm, style, ms=3, label=f"{c['name']}: {key[0]}")
    diff.set(xlabel=f"PZT{pzt} extension Δl{pzt} (µm)", ylabel=f"curve − {ref['name']} (nm)")
    diff.grid(alpha=0.3)
    if len(result["curves"]) > 1:
        diff.legend(fontsize=8)
    fig.suptitle(f"Figure 5: PZT{pzt} extended alone, the others at 0 µm")
    fig.savefig(out, dpi=110)
    return out
