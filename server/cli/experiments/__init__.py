"""One module per experiment; list it here to make it a ``microstage experiment`` command.

The registry holds each command's name and help text, so that ``microstage experiment
--help`` lists them all without importing any: a run imports only the module it names
(the others bring the calibration, the models and matplotlib's helpers, ~0.1 s).
Each module's ``NAME`` and ``HELP`` are read from here (``help_for``).
"""

from __future__ import annotations

from typing import NamedTuple


class ExperimentEntry(NamedTuple):
    module: str  # provides ``server.cli.experiment.Experiment``
    help: str


_PKG = "server.cli.experiments."
EXPERIMENTS: dict[str, ExperimentEntry] = {
    "workspace": ExperimentEntry(
        _PKG + "workspace",
        "x, y, γ extremes of the reachable workspace for a PZT stroke range (section 6)",
    ),
    "table1": ExperimentEntry(
        _PKG + "table1",
        "Table I: max |linear − non-linear| with each PZT extended alone from 0 to S",
    ),
    "sweep": ExperimentEntry(
        _PKG + "sweep", "Figure 5: PZT i extended 0 … 10 µm in 1 µm steps, pose of each model"
    ),
    "random-points": ExperimentEntry(
        _PKG + "random_points",
        "Tables II/III: N random reachable points, end-effector open and closed loop",
    ),
    "calibrate": ExperimentEntry(
        _PKG + "calibrate",
        "fit a linear (eq. 5) or quadratic kinematic model from a design or a file; validate it",
    ),
    "ablation": ExperimentEntry(
        _PKG + "ablation",
        "switch each simulated plant term off in turn and rerun Table III's protocol",
    ),
    "step": ExperimentEntry(
        _PKG + "step",
        "step response (settling time, overshoot) of a PZT or pose step, open and closed loop",
    ),
    "bode": ExperimentEntry(
        _PKG + "bode",
        "inner servo loop's frequency response (target → pose) with and without the notch",
    ),
    "scan": ExperimentEntry(
        _PKG + "scan",
        "a scan path (raster, snake, spiral, Lissajous, points) verified, then followed: "
        "tracking error per line",
    ),
}
EXPERIMENT_MODULES: tuple[str, ...] = tuple(e.module for e in EXPERIMENTS.values())


def help_for(name: str) -> str:
    """The registered help text of experiment ``name`` (its module's ``HELP``)."""
    return EXPERIMENTS[name].help
