"""The Bode figure of the inner servo loop: target → pose magnitude in x, y and γ, and the
phase in x, for each servo setting, with the flexure modes marked.

Drawn like every CLI figure (``server.cli.plotting.new_figure``): a bare matplotlib
``Figure`` on an Agg canvas, no pyplot, no global state.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from server.cli.plotting import new_figure

_COLOURS = ("tab:blue", "tab:red", "tab:gray")


def plot_bode(result: dict[str, Any], path: str | Path) -> Path:
    """Draw a bode result dict (``sim.experiments.bode``) to a PNG at ``path``."""
    out = Path(path)
    fig = new_figure(10.0, 8.0)
    ax_xy, ax_g, ax_ph = fig.subplots(3, 1, sharex=True)
    f = result["f_hz"]
    for i, c in enumerate(result["curves"]):
        colour = _COLOURS[i % len(_COLOURS)]
        label = f"{c['label']} (gain margin {c['gain_margin']:.1f}x)"
        ax_xy.semilogx(f, c["pose_db"]["x_um"], color=colour, lw=1.4, label=label)
        ax_xy.semilogx(f, c["pose_db"]["y_um"], color=colour, lw=0.9, ls="--")
        ax_g.semilogx(f, c["pose_db"]["gamma_urad"], color=colour, lw=1.4)
        ax_ph.semilogx(f, c["pose_deg"]["x_um"], color=colour, lw=1.2)
    for ax in (ax_xy, ax_g, ax_ph):
        for m in result["modes_hz"]:
            ax.axvline(m, color="k", ls=":", lw=0.8)
        ax.grid(alpha=0.3, which="both")
    for ax in (ax_xy, ax_g):
        ax.axhline(0.0, color="k", lw=0.6)
        ax.axhline(-3.0, color="k", lw=0.5, ls="--")
    ax_xy.set_ylabel("x (solid), y (dashed): dB")
    ax_g.set_ylabel("γ: dB")
    ax_ph.set_ylabel("x phase (°)")
    ax_ph.set_xlabel("frequency (Hz); dotted: the flexure modes " + ", ".join(
        f"{m:.0f}" for m in result["modes_hz"]) + " Hz")  # fmt: skip
    ax_xy.legend(fontsize=8, loc="lower left")
    ax_xy.set_ylim(-50, 20)
    ax_g.set_ylim(-50, 20)
    fig.suptitle("Inner servo loop: PZT targets → end-effector pose (linearised, 10 kHz)")
    fig.savefig(out, dpi=110)
    return out
