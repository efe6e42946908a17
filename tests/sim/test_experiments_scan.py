"""The scan experiment on the simulated stage: the target, refusals, the result's shape."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim import paper
from sim.experiments.scan import ScanRefusedError, run_scan
from sim.scan import ScanSpec

MID = paper.JACOBIAN_EXPERIMENTAL @ np.full(3, 5.0)


def _raster(lines: int, rate_hz: float, **kw: object) -> ScanSpec:
    return ScanSpec("raster", (float(MID[0]), float(MID[1])), float(MID[2]), (10.0, 10.0),
                    lines=lines, line_rate_hz=rate_hz, **kw)  # type: ignore[arg-type]  # fmt: skip


def test_the_target_10_um_raster_at_10_lines_per_s_closed_loop_with_feedforward() -> None:
    """Issue 24's target: true RMS tracking error ≤ 20 nm on every line, turnarounds out."""
    r = run_scan(_raster(100, 10.0), "closed", True, seed=1)
    assert r.verification.ok
    assert len(r.metrics.lines) == 100
    worst = max(m.true.rms_um for m in r.metrics.lines if m.true is not None)
    assert worst <= 0.020
    # the probes see their own noise on top (25 nm, 12 nm a reading)
    assert r.metrics.measured.rms_um > r.metrics.true.rms_um  # type: ignore[union-attr]


def test_the_feedforward_is_what_makes_the_closed_loop_track() -> None:
    spec = _raster(6, 10.0)
    plain = run_scan(spec, "closed", False, check=False)
    fed = run_scan(spec, "closed", True)
    assert not plain.verification.ok  # beyond the band the servo follows without it
    assert fed.metrics.true.rms_um < 0.2 * plain.metrics.true.rms_um  # type: ignore[union-attr]


def test_a_refused_path_is_not_run() -> None:
    with pytest.raises(ScanRefusedError, match="cannot follow") as err:
        run_scan(_raster(100, 2000.0), "closed", True)
    assert not err.value.verification.ok


def test_the_result_is_summary_and_lines_in_json() -> None:
    r = run_scan(_raster(2, 10.0, backward_data=True), "open", True, seed=2)
    d = r.to_dict()
    json.dumps(d, allow_nan=False)
    assert {"summary", "lines", "spec", "verification", "loop", "feedforward"} <= set(d)
    assert [(m["line"], m["direction"]) for m in d["lines"]] == [
        (0, "forward"), (0, "backward"), (1, "forward"), (1, "backward"),
    ]  # fmt: skip
    assert all(m["rms_true_um"] is not None for m in d["lines"])
    assert d["summary"]["lines"] == 4
