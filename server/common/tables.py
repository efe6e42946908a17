"""The paper's Table III from a run's stored points, for whoever reads the store."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sim.engine import mean_abs_error


def mean_abs_errors(points: Sequence[dict[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
    """Per loop mode, the mean absolute errors (``sim.engine.mean_abs_error``): measured
    (the eddy-current probes, every stage) and true (only a simulator knows it)."""
    out: dict[str, dict[str, dict[str, float]]] = {"measured": {}, "true": {}}
    for mode in ("open", "closed"):
        series = [p for p in points if p["loop"] == mode]
        for kind, key in (("measured", "abs_error"), ("true", "true_abs_error")):
            mean = mean_abs_error(series, key)
            if mean is not None:
                out[kind][mode] = mean
    return out
