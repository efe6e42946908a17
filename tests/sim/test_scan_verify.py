"""Verification: limits at every sample, refusals naming the limit, the time scale that fits."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sim import paper
from sim.models import QuadraticModel
from sim.scan import ScanLimits, ScanSpec, ServoModel, TablePoint, build_path, slowed, verify
from sim.scan.verify import _follow_peak, _follow_scale
from sim.workspace import DEFAULT_STROKE

MID = paper.JACOBIAN_EXPERIMENTAL @ np.full(3, 5.0)  # the middle of the stroke
CENTRE = (float(MID[0]), float(MID[1]))
GAMMA = float(MID[2])
RATE_HZ = 1000.0


def _raster(line_rate_hz: float, lines: int = 100, **kw: object) -> ScanSpec:
    return ScanSpec("raster", kw.pop("center_um", CENTRE), GAMMA, (10.0, 10.0),  # type: ignore[arg-type]
                    lines=lines, line_rate_hz=line_rate_hz, **kw)  # type: ignore[arg-type]  # fmt: skip


def test_the_target_raster_passes_with_feedforward() -> None:
    v = verify(_raster(10.0), RATE_HZ, feedforward=True)
    assert v.ok
    assert v.violations == ()
    assert v.time_scale == 1.0
    assert v.worst.ratio is not None
    assert v.worst.ratio < 1.0
    d = v.to_dict()
    json.dumps(d, allow_nan=False)
    assert {"ok", "violations", "time_scale", "worst", "peaks", "limits", "servo"} <= set(d)


def test_a_path_beyond_the_workspace_is_refused_naming_pzt_and_segment() -> None:
    v = verify(_raster(10.0, lines=10, center_um=(CENTRE[0] + 8.0, CENTRE[1])), RATE_HZ)
    assert not v.ok
    assert v.time_scale is None
    ws = [x for x in v.violations if x.limit == "workspace"]
    assert ws
    assert {x.element for x in ws} <= {"PZT1", "PZT2", "PZT3"}
    for x in ws:
        assert x.time_scale is None
        assert x.element in x.message
        assert "workspace" in x.message
        assert x.where.kind in {"line", "turnaround", "run_up", "run_out", "flyback"}
        lo, hi = (DEFAULT_STROKE.min_um, DEFAULT_STROKE.max_um)
        assert x.value > hi or x.value < lo


def test_a_full_size_raster_at_2000_lines_per_s_is_refused_by_what_the_plant_follows() -> None:
    spec = _raster(2000.0)
    v = verify(spec, RATE_HZ, feedforward=True)
    assert not v.ok
    follow = [x for x in v.violations if x.limit == "follow"]
    assert "x" in {x.element for x in follow}
    assert all("cannot follow" in x.message and "Hz" in x.message for x in follow)
    assert v.time_scale is not None
    assert v.time_scale > 10.0
    slow = verify(slowed(spec, v.time_scale), RATE_HZ, feedforward=True)
    assert slow.ok, [x.message for x in slow.violations]


def test_a_slowed_path_passes_at_the_reported_time_scale_without_feedforward() -> None:
    spec = _raster(30.0, lines=20)
    v = verify(spec, RATE_HZ, feedforward=False)
    assert not v.ok
    assert v.time_scale is not None
    assert v.time_scale > 1.0
    assert verify(slowed(spec, v.time_scale), RATE_HZ, feedforward=False).ok
    assert not verify(slowed(spec, v.time_scale / 1.3), RATE_HZ, feedforward=False).ok


def _two_points(rate_hz: float) -> tuple[ScanSpec, np.ndarray, float]:
    d = np.array([3.0, -2.0, 50.0])  # the move in x µm, y µm, γ µrad
    pts = (TablePoint(0.0, 0.0), TablePoint(float(d[0]), float(d[1]), GAMMA + float(d[2])))
    spec = ScanSpec("points", CENTRE, GAMMA, line_rate_hz=rate_hz, points=pts)
    return spec, np.abs(np.linalg.solve(paper.JACOBIAN_EXPERIMENTAL, d)), 0.2 / rate_hz


def _peak(v: object, quantity: str, element: str) -> float:
    return next(p.value for p in v.peaks if (p.quantity, p.element) == (quantity, element))  # type: ignore[attr-defined]


def test_pzt_peaks_of_a_minimum_jerk_move_are_the_textbook_ones() -> None:
    spec, l_move, t_move = _two_points(5.0)
    v = verify(spec, RATE_HZ)
    lim = ScanLimits()
    for i in range(3):
        vel = _peak(v, "velocity", f"PZT{i + 1}")
        assert vel == pytest.approx(1.875 * l_move[i] / t_move, rel=3e-3)  # 15/8 D/T
        acc = _peak(v, "acceleration", f"PZT{i + 1}")
        assert acc == pytest.approx(10 * math.sqrt(3) / 3 * l_move[i] / t_move**2, rel=3e-3)
        cur = _peak(v, "current", f"PZT{i + 1}")
        assert cur == pytest.approx(lim.capacitance_uf * 1e-6 * lim.slope_v_per_um * vel)


def test_rate_limits_give_their_own_time_scales() -> None:
    spec, l_move, t_move = _two_points(5.0)
    vmax = 1.875 * float(l_move.max()) / t_move
    v = verify(spec, RATE_HZ, limits=ScanLimits(pzt_velocity_um_s=vmax / 3.0))
    assert {x.limit for x in v.violations} == {"pzt_velocity"}
    assert v.time_scale is not None
    assert 3.0 <= v.time_scale <= 3.0 * 1.02
    amax = 10 * math.sqrt(3) / 3 * float(l_move.max()) / t_move**2
    v = verify(spec, RATE_HZ, limits=ScanLimits(pzt_accel_um_s2=amax / 4.0))
    assert {x.limit for x in v.violations} == {"pzt_acceleration"}
    assert v.time_scale is not None
    assert 2.0 <= v.time_scale <= 2.0 * 1.02
    v = verify(spec, RATE_HZ, limits=ScanLimits(amplifier_current_a=1e-4))
    assert "amplifier_current" in {x.limit for x in v.violations}


def test_the_follow_scale_of_a_tone_is_its_frequency_over_the_band() -> None:
    rate, f_tone, band = 20_000.0, 600.0, 388.0
    t = np.arange(int(0.5 * rate)) / rate
    window = np.sin(np.pi * t / t[-1]) ** 4  # smooth ends: a line spectrum, no sidebands
    x = window * np.sin(2 * np.pi * f_tone * t)
    assert _follow_peak(x, rate, band)[0] == pytest.approx(1.0, rel=1e-2)  # all of it above
    assert _follow_scale(x, rate, band, 0.08) == pytest.approx(f_tone / band, rel=0.02)


def test_a_lissajous_above_the_band_fits_at_its_time_scale() -> None:
    # u at f_u = R/2 = 600 Hz, above the 388 Hz the servo follows with the feed-forward
    spec = ScanSpec("lissajous", CENTRE, GAMMA, (2.0, 0.2), lines=40, line_rate_hz=1200.0)
    v = verify(spec, 4000.0, feedforward=True)
    assert "x" in {x.element for x in v.violations if x.limit == "follow"}
    assert v.time_scale is not None
    assert v.time_scale > 600.0 / ServoModel().follow_band_hz[0]
    assert verify(slowed(spec, v.time_scale), 4000.0).ok
    assert not verify(slowed(spec, v.time_scale / 1.1), 4000.0).ok


def test_the_voltage_the_pzts_need_is_checked() -> None:
    v = verify(_raster(10.0, lines=10), RATE_HZ, limits=ScanLimits(voltage_max_v=50.0))
    volts = [x for x in v.violations if x.limit == "voltage"]
    assert volts
    assert all(x.time_scale is None and "V" in x.message for x in volts)
    assert v.time_scale is None


def test_a_calibrated_model_is_checked_through_its_exact_inverse() -> None:
    quad = np.zeros((3, 6))
    quad[0, 0] = 0.01  # x gains 0.01 µm per µm² of PZT1
    model = QuadraticModel(paper.JACOBIAN_EXPERIMENTAL, quad, DEFAULT_STROKE)
    spec = _raster(10.0, lines=5)
    v = verify(spec, RATE_HZ, model=model)
    peak = next(p for p in v.peaks if (p.quantity, p.element) == ("extension_max", "PZT1"))
    pose = build_path(spec).evaluate(np.array([peak.where.t_s]))[0]
    assert peak.value == pytest.approx(float(model.inverse(pose)[0, 0]))
    linear = next(p for p in verify(spec, RATE_HZ).peaks if
                  (p.quantity, p.element) == ("extension_max", "PZT1"))  # fmt: skip
    assert abs(peak.value - linear.value) > 1e-3  # not the constant J's


def test_the_band_is_capped_at_the_stream_nyquist_frequency() -> None:
    sm = ServoModel()
    assert sm.band_hz(True, 1000.0) == sm.follow_band_hz
    assert sm.band_hz(True, 500.0) == (250.0, 250.0, 250.0)
    assert sm.band_hz(False, 1000.0) == sm.plain_band_hz


def test_bad_rates_are_refused() -> None:
    with pytest.raises(ValueError, match="rate_hz must be finite and > 0"):
        verify(_raster(10.0, lines=2), 0.0)
