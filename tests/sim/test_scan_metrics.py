"""Tracking metrics against cases computed by hand."""

from __future__ import annotations

import numpy as np
import pytest

from sim.scan import ScanSpec, Trajectory, build_path, sample, tracking_metrics


def _raster(lines: int = 3, backward: bool = False) -> Trajectory:
    spec = ScanSpec("raster", (0.5, 0.9), -380.0, lines=lines, line_rate_hz=10.0,
                    backward_data=backward)  # fmt: skip
    return sample(build_path(spec), 1000.0)


def test_a_constant_offset_gives_that_error_on_every_line() -> None:
    tr = _raster()
    measured = tr.position + np.array([0.03, 0.04, 0.5])
    m = tracking_metrics(tr, measured)
    assert len(m.lines) == 3
    for line in m.lines:
        f = line.measured
        assert (f.rms_um, f.peak_um) == pytest.approx((0.05, 0.05))  # √(0.03² + 0.04²)
        assert (f.rms_x_um, f.rms_y_um) == pytest.approx((0.03, 0.04))
        assert (f.rms_gamma_urad, f.peak_gamma_urad) == pytest.approx((0.5, 0.5))
        assert line.true is None
    d = m.to_dict()
    assert set(d) == {"summary", "lines"}
    assert d["lines"][0]["rms_true_um"] is None
    assert d["lines"][0]["peak_true_um"] is None
    assert d["summary"]["rms_measured_um"] == pytest.approx(0.05)
    assert d["summary"]["max_line_rms_true_um"] is None


def test_errors_outside_the_data_segments_are_excluded() -> None:
    tr = _raster()
    measured = tr.position.copy()
    measured[~tr.data_mask(), 0] += 5.0  # turnarounds, flybacks, run-up, run-out way off
    m = tracking_metrics(tr, measured, true=tr.position)
    assert m.measured.peak_um == 0.0
    assert m.true is not None
    assert m.true.rms_um == 0.0


def test_one_line_alternating_error_and_the_worst_line() -> None:
    tr = _raster()
    true = tr.position.copy()
    lo, hi = tr.sample_range(next(k for k, s in enumerate(tr.segments) if s.data and s.line == 1))
    signs = np.where(np.arange(hi - lo) % 2 == 0, 1.0, -1.0)
    true[lo:hi, 1] += 0.02 * signs  # ±20 nm in y on line 1 alone
    true[lo, 1] += 0.1  # and one 120 nm sample
    m = tracking_metrics(tr, tr.position, true=true)
    line1 = m.lines[1]
    assert line1.true is not None
    n = hi - lo
    expected = np.sqrt(((n - 1) * 0.02**2 + 0.12**2) / n)
    assert line1.true.rms_um == pytest.approx(expected)
    assert line1.true.peak_um == pytest.approx(0.12)
    assert m.worst.line == 1
    assert m.lines[0].true is not None
    assert m.lines[0].true.rms_um == 0.0
    assert m.to_dict()["summary"]["worst_line"] == {"line": 1, "direction": "forward"}


def test_lines_are_per_line_and_direction_in_time_order() -> None:
    tr = _raster(lines=2, backward=True)
    m = tracking_metrics(tr, tr.position)
    assert [(x.line, x.direction) for x in m.lines] == [
        (0, "forward"), (0, "backward"), (1, "forward"), (1, "backward"),
    ]  # fmt: skip
    assert all(a.t_stop_s < b.t_start_s for a, b in zip(m.lines, m.lines[1:], strict=False))


def test_shapes_must_match_the_trajectory() -> None:
    tr = _raster()
    with pytest.raises(ValueError, match=r"measured must have shape"):
        tracking_metrics(tr, tr.position[:-1])
    with pytest.raises(ValueError, match=r"true must have shape"):
        tracking_metrics(tr, tr.position, true=tr.position[:, :2])
