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
            name = f"{mode} loop (true)"
            if loop.get("stepped", {}).get(key):  # the figures of the DOF stepped
                name += (
                    f": overshoot {loop['overshoot_percent'][key]:.1f} %"
                    f" (probes {loop['measured_overshoot_percent'][key]:.1f} %)"
                )
            ax.plot(t_ms, tr[key], color=colour, lw=1.5, label=name)
        ax.axhline(result["desired"][key], color="k", ls="--", lw=0.8, label="desired")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in axes:
        ax.legend(fontsize=8, loc="lower right")
    axes[-1].set_xlabel("time after the setpoint (ms); faint: eddy-current readings")
    d, s = result["desired"], result.get("start")
    where = f"({d['x_um']:g} µm, {d['y_um']:g} µm, {d['gamma_urad']:g} µrad)"
    origin = "rest" if s is None else f"({s['x_um']:g}, {s['y_um']:g}, {s['gamma_urad']:g})"
    what = (
        f"PZT{result['pzt']} step to {result['um']:g} µm"
        if result.get("pzt") is not None
        else f"pose step from {origin} to {where}"
    )
    fig.suptitle(f"Step response of the simulated stage: {what}")
    fig.savefig(out, dpi=110)
    return out
