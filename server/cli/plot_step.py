"""The step-response figure: x, y, γ against time, open and closed loop, true and measured.

Drawn like every CLI figure (``server.cli.plotting.new_figure``): a bare matplotlib
``Figure`` on an Agg canvas, no pyplot, no global state.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from server.cli.plotting import LOOP_COLOURS, PANELS, new_figure


def plot_step(result: dict[str, Any], path: str | Path) -> Path:
    """Draw a step result dict (``sim.experiments.step``) to a PNG at ``path``."""
    out = Path(path)
    fig = new_figure(10.0, 7.0)
    axes = fig.subplots(3, 1, sharex=True)
    for ax, (key, label) in zip(axes, PANELS, strict=True):
        for mode, loop in result["loops"].items():
            tr = loop["trace"]
            t_ms = [1e3 * t for t in tr["t_s"]]
            colour = LOOP_COLOURS.get(mode, "k")
            ax.plot(t_ms, tr["measured"][key], color=colour, lw=0.6, alpha=0.35)
            ax.plot(t_ms, tr[key], color=colour, lw=1.5, label=f"{mode} loop (true)")
        ax.axhline(result["desired"][key], color="k", ls="--", lw=0.8, label="desired")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="lower right")
    axes[-1].set_xlabel("time after the setpoint (ms); faint: eddy-current readings")
    what = (
        f"PZT{result['pzt']} step to {result['um']:g} µm"
        if result.get("pzt") is not None
        else "pose step"
    )
    fig.suptitle(f"Step response of the simulated stage: {what}")
    fig.savefig(out, dpi=110)
    return out
