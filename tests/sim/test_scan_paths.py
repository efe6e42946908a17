"""Scan paths: C2 at every joint, derivatives by finite differences, timing, segments."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from sim.scan import ScanSpec, TablePoint, build_path, sample, slowed
from sim.scan.path import Path

CENTRE = (0.5, 0.9)
GAMMA = -380.0
POINTS = (TablePoint(0.0, 0.0), TablePoint(2.0, -1.0, -300.0), TablePoint(-1.0, 3.0, None, 0.02))
SPECS = {
    "raster": ScanSpec("raster", CENTRE, GAMMA, lines=5, line_rate_hz=10.0),
    "raster retrace": ScanSpec(
        "raster",
        CENTRE,
        GAMMA,
        lines=4,
        line_rate_hz=5.0,
        backward_data=True,
        rotation_deg=30.0,
        gamma_span_urad=100.0,
    ),
    "snake": ScanSpec("snake", CENTRE, GAMMA, size_um=(8.0, 4.0), lines=5, line_rate_hz=20.0),
    "spiral": ScanSpec("spiral", CENTRE, GAMMA, size_um=(10.0, 6.0), lines=4, line_rate_hz=10.0),
    "lissajous": ScanSpec("lissajous", CENTRE, GAMMA, lines=8, line_rate_hz=20.0),
    "points": ScanSpec("points", CENTRE, GAMMA, line_rate_hz=10.0, points=POINTS),
}


def _scale(path: Path) -> tuple[float, float, float]:
    """Peak |p − p(0)|, |v|, |a| over the path: the sizes errors are relative to."""
    t = np.linspace(0.0, path.duration_s, 4001)
    p, v, a = path.evaluate(t)
    return float(np.abs(p - p[0]).max()), float(np.abs(v).max()), float(np.abs(a).max())


def _check_c2(path: Path) -> None:
    """Position, velocity and acceleration agree on both sides of every joint."""
    ps, vs, as_ = _scale(path)
    for s in path.segments[1:]:
        eps = 1e-12 * max(1.0, s.t_start_s)  # a few ulps of t: the pieces on either side
        p, v, a = path.evaluate(np.array([s.t_start_s - eps, s.t_start_s + eps]))
        # each side moved by eps at the rate of the next derivative
        assert_allclose(p[0], p[1], atol=1e-9 * max(ps, 1.0) + 4 * eps * vs, err_msg=s.kind)
        assert_allclose(v[0], v[1], atol=1e-9 * max(vs, 1.0) + 4 * eps * as_, err_msg=s.kind)
        assert_allclose(a[0], a[1], atol=1e-7 * max(as_, 1.0), err_msg=s.kind)


def _check_derivatives(path: Path, rng: np.random.Generator) -> None:
    """Central differences of the position and the velocity give velocity and acceleration."""
    _, vs, as_ = _scale(path)
    h = path.duration_s * 1e-6
    joints = np.array([s.t_start_s for s in path.segments])
    t = rng.uniform(h * 2, path.duration_s - h * 2, 200)
    t = t[np.min(np.abs(t[:, None] - joints[None, :]), axis=1) > 4 * h]  # one piece each side
    p1, v1, _ = path.evaluate(t - h)
    p2, v2, _ = path.evaluate(t + h)
    _, v, a = path.evaluate(t)
    assert_allclose((p2 - p1) / (2 * h), v, atol=1e-5 * max(vs, 1.0))
    assert_allclose((v2 - v1) / (2 * h), a, atol=1e-5 * max(as_, 1.0))


def _check_rest_at_ends(path: Path) -> None:
    _, vs, as_ = _scale(path)
    _, v, a = path.evaluate(np.array([0.0, path.duration_s]))
    assert np.abs(v).max() <= 1e-9 * max(vs, 1.0)
    assert np.abs(a).max() <= 1e-9 * max(as_, 1.0)


@pytest.mark.parametrize("name", list(SPECS))
def test_every_pattern_is_c2_at_rest_at_its_ends_with_exact_derivatives(name: str) -> None:
    path = build_path(SPECS[name])
    _check_c2(path)
    _check_rest_at_ends(path)
    _check_derivatives(path, np.random.default_rng(1))


_patterns = st.sampled_from(["raster", "snake", "spiral", "lissajous"])


@given(
    pattern=_patterns,
    size=st.tuples(st.floats(0.5, 20.0), st.floats(0.5, 20.0)),
    rotation=st.floats(-180.0, 180.0),
    span=st.floats(-200.0, 200.0),
    lines=st.integers(2, 12).map(lambda n: 2 * n),
    rate=st.floats(0.5, 200.0),
    fraction=st.floats(0.3, 0.9),
    backward=st.booleans(),
)
@settings(max_examples=60, deadline=None)
def test_random_specs_give_c2_paths(  # type: ignore[no-untyped-def]
    pattern, size, rotation, span, lines, rate, fraction, backward
) -> None:
    spec = ScanSpec(pattern, CENTRE, GAMMA, size, rotation, span, lines, 50, rate, None,
                    True, backward, fraction)  # fmt: skip
    path = build_path(spec)
    _check_c2(path)
    _check_rest_at_ends(path)
    _check_derivatives(path, np.random.default_rng(lines))


def test_raster_lines_run_at_constant_speed_on_evenly_spaced_rows() -> None:
    spec = ScanSpec("raster", (1.0, -2.0), GAMMA, size_um=(10.0, 6.0), lines=4, line_rate_hz=10.0,
                    rotation_deg=90.0)  # fmt: skip
    path = build_path(spec)
    data = [s for s in path.segments if s.data]
    assert [s.line for s in data] == [0, 1, 2, 3]
    assert all(s.kind == "line" and s.direction == "forward" for s in data)
    v_expected = 10.0 / (0.8 / 10.0)  # W / (f P)
    rows = []
    for s in data:
        t = np.linspace(s.t_start_s, s.t_stop_s, 7)
        p, v, a = path.evaluate(t)
        # rotated by 90°: the lines run along +y, stepped along −x
        assert_allclose(v[:, :2], np.tile([0.0, v_expected], (7, 1)), atol=1e-9 * v_expected)
        assert_allclose(a, 0.0, atol=1e-6)
        assert_allclose(p[[0, -1], 1], [-2.0 - 5.0, -2.0 + 5.0], atol=1e-9)
        rows.append(p[0, 0])
    assert_allclose(rows, [1.0 + 3.0, 1.0 + 1.0, 1.0 - 1.0, 1.0 - 3.0], atol=1e-9)
    # four periods, but the first run-up and the last run-out are a quarter of a return each
    assert path.duration_s == pytest.approx(4 / 10.0 - 0.2 / 10.0 / 2, rel=1e-12)


def test_snake_alternates_and_retrace_records_both_ways() -> None:
    snake = build_path(ScanSpec("snake", CENTRE, GAMMA, lines=3, line_rate_hz=10.0))
    dirs = [(s.line, s.direction) for s in snake.segments if s.data]
    assert dirs == [(0, "forward"), (1, "backward"), (2, "forward")]
    retrace = build_path(ScanSpec("raster", CENTRE, GAMMA, lines=2, line_rate_hz=10.0,
                                  backward_data=True))  # fmt: skip
    dirs = [(s.line, s.direction) for s in retrace.segments if s.data]
    assert dirs == [(0, "forward"), (0, "backward"), (1, "forward"), (1, "backward")]
    no_back = build_path(ScanSpec("snake", CENTRE, GAMMA, lines=3, line_rate_hz=10.0,
                                  backward_data=False))  # fmt: skip
    assert [s.direction for s in no_back.segments if s.data] == ["forward", "forward"]


def test_pixel_time_and_line_rate_describe_the_same_raster() -> None:
    a = build_path(ScanSpec("raster", CENTRE, GAMMA, lines=3, points_per_line=40,
                            line_rate_hz=25.0))  # fmt: skip
    tau = 0.8 / 25.0 / 40  # data time f P over M pixels
    b = build_path(ScanSpec("raster", CENTRE, GAMMA, lines=3, points_per_line=40,
                            pixel_time_s=tau))  # fmt: skip
    t = np.linspace(0.0, a.duration_s, 301)
    assert b.duration_s == pytest.approx(a.duration_s)
    for x, y in zip(a.evaluate(t), b.evaluate(t), strict=True):
        assert_allclose(x, y, atol=1e-9)


def test_spiral_starts_at_the_centre_and_ends_on_the_rim() -> None:
    spec = ScanSpec("spiral", CENTRE, GAMMA, size_um=(10.0, 6.0), lines=5, line_rate_hz=10.0)
    path = build_path(spec)
    p, _, _ = path.evaluate(np.array([0.0, path.duration_s]))
    assert_allclose(p[0, :2], CENTRE, atol=1e-12)
    rim = ((p[1, 0] - CENTRE[0]) / 5.0) ** 2 + ((p[1, 1] - CENTRE[1]) / 3.0) ** 2
    assert rim == pytest.approx(1.0)
    rings = [s for s in path.segments if s.kind == "line"]
    assert len(rings) == 5
    assert all(s.t_stop_s - s.t_start_s == pytest.approx(0.1) for s in rings)


def test_lissajous_frequencies_and_frame() -> None:
    spec = ScanSpec("lissajous", CENTRE, GAMMA, size_um=(8.0, 4.0), lines=10, line_rate_hz=50.0)
    path = build_path(spec)
    tr = sample(path, 20_000.0)
    assert np.abs(tr.position[:, 0] - CENTRE[0]).max() <= 4.0 + 1e-9
    assert np.abs(tr.position[:, 1] - CENTRE[1]).max() <= 2.0 + 1e-9
    # u: f_u = R/2 = 25 Hz; w: f_u (n − 1)/n with n = 5 cycles
    figure = (tr.t_s >= 0.08) & (tr.t_s < 0.28)  # the envelope's plateau: 5 cycles of u
    spectrum = np.abs(np.fft.rfft(tr.position[figure, 0] - CENTRE[0]))
    freqs = np.fft.rfftfreq(int(figure.sum()), 1 / 20_000.0)
    assert freqs[np.argmax(spectrum)] == pytest.approx(25.0)
    spectrum_w = np.abs(np.fft.rfft(tr.position[figure, 1] - CENTRE[1]))
    assert freqs[np.argmax(spectrum_w)] == pytest.approx(20.0)
    assert len([s for s in path.segments if s.kind == "line"]) == 10


def test_points_dwell_at_rest_on_each_point_with_its_gamma() -> None:
    spec = SPECS["points"]
    path = build_path(spec)
    dwells = [s for s in path.segments if s.kind == "dwell"]
    assert [s.line for s in dwells] == [0, 1, 2]
    assert dwells[2].t_stop_s - dwells[2].t_start_s == pytest.approx(0.02)
    for s, q in zip(dwells, POINTS, strict=True):
        p, v, _ = path.evaluate(np.array([0.5 * (s.t_start_s + s.t_stop_s)]))
        g = GAMMA if q.gamma_urad is None else q.gamma_urad
        assert_allclose(p[0], [CENTRE[0] + q.u_um, CENTRE[1] + q.w_um, g], atol=1e-12)
        assert_allclose(v[0], 0.0, atol=1e-12)


@pytest.mark.parametrize("name", list(SPECS))
def test_slowed_is_the_same_path_on_a_stretched_clock(name: str) -> None:
    spec, k = SPECS[name], 2.5
    fast, slow = build_path(spec), build_path(slowed(spec, k))
    assert slow.duration_s == pytest.approx(k * fast.duration_s)
    t = np.linspace(0.0, fast.duration_s, 257)
    p, v, a = fast.evaluate(t)
    ps, vs, as_ = slow.evaluate(k * t)
    assert_allclose(ps, p, atol=1e-9)
    assert_allclose(vs, v / k, atol=1e-9 * max(1.0, np.abs(v).max()))
    assert_allclose(as_, a / k**2, atol=1e-8 * max(1.0, np.abs(a).max()))


def test_sampling_labels_every_sample_with_its_segment() -> None:
    path = build_path(SPECS["raster"])
    tr = sample(path, 1000.0)
    assert len(tr) == math.ceil(path.duration_s * 1000.0 - 1e-9) + 1
    assert_allclose(np.diff(tr.t_s), 1e-3)
    rows = tr.segment_table()
    assert rows[0]["start"] == 0
    assert rows[-1]["stop"] == len(tr)
    assert all(a["stop"] == b["start"] for a, b in itertools.pairwise(rows))
    for k, row in enumerate(rows):
        ts = tr.t_s[row["start"] : row["stop"]]
        assert np.all(ts >= row["t_start_s"] - 1e-12)
        if k < len(rows) - 1:
            assert np.all(ts < row["t_stop_s"])
    assert tr.data_mask().sum() == sum(r["stop"] - r["start"] for r in rows if r["data"])


def test_frames_follow_scanspec_terms() -> None:
    spec = ScanSpec("raster", CENTRE, GAMMA, lines=3, points_per_line=8, line_rate_hz=10.0)
    fr = sample(build_path(spec), 1000.0).frames()
    assert len(fr["gap"]) == 24
    assert fr["gap"][::8] == [True] * 3
    assert not any(fr["gap"][1:8])
    x_lo, x_hi = np.array(fr["lower"]["x_um"]), np.array(fr["upper"]["x_um"])
    assert_allclose(x_hi - x_lo, 10.0 / 8)  # a pixel's width along the line
    assert_allclose(x_lo[0], CENTRE[0] - 5.0, atol=1e-9)
    assert_allclose(fr["duration"], 0.8 / 10.0 / 8)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"pattern": "zigzag"}, "pattern must be one of"),
        ({"lines": 0}, "lines must be in"),
        ({"lines": 2.5}, "lines must be an integer"),
        ({"size_um": (10.0, -1.0)}, "size_um must be >= 0"),
        ({"center_um": (math.nan, 0.0)}, r"center_um\[0\] must be finite"),
        ({"line_rate_hz": None}, "exactly one of line_rate_hz and pixel_time_s"),
        ({"pixel_time_s": 1e-3}, "exactly one of line_rate_hz and pixel_time_s"),
        ({"line_rate_hz": -1.0}, "line_rate_hz must be > 0"),
        ({"data_fraction": 1.0}, "data_fraction must be in"),
        ({"backward_data": "yes"}, "backward_data must be true or false"),
        ({"pattern": "lissajous", "lines": 5}, "even number of lines"),
        ({"pattern": "points"}, "a points scan needs"),
        ({"points": POINTS}, "points are for the points pattern"),
    ],
)
def test_bad_specs_are_refused_naming_the_field(change: dict[str, object], match: str) -> None:
    base: dict[str, object] = {"pattern": "raster", "center_um": CENTRE, "gamma_urad": GAMMA,
                               "line_rate_hz": 10.0}  # fmt: skip
    with pytest.raises(ValueError, match=match):
        ScanSpec(**{**base, **change})  # type: ignore[arg-type]


def test_spec_round_trips_through_its_dict() -> None:
    for spec in SPECS.values():
        assert ScanSpec.from_dict(spec.to_dict()) == spec
    with pytest.raises(ValueError, match="unknown scan field"):
        ScanSpec.from_dict({**SPECS["raster"].to_dict(), "speed": 1})
