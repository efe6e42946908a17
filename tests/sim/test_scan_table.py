"""A table of points from CSV or JSON text: columns, aliases, and errors naming the row."""

from __future__ import annotations

import json

import pytest

from sim.scan import ScanSpec, TablePoint, parse_points


def test_csv_with_a_header_in_any_order_and_comments() -> None:
    text = "# a frame's corners\ny_um, x_um, gamma_urad\n1, 2, -300\n\n3,4,\n"
    assert parse_points(text) == (TablePoint(2.0, 1.0, -300.0), TablePoint(4.0, 3.0, None))


def test_csv_without_a_header_reads_x_y_gamma_dwell() -> None:
    assert parse_points("0,0\n1.5,-2,-100,0.25\n") == (
        TablePoint(0.0, 0.0),
        TablePoint(1.5, -2.0, -100.0, 0.25),
    )


def test_json_objects_arrays_and_the_points_wrapper() -> None:
    rows = [{"x_um": 1, "y_um": 2}, [3, 4, -200.0], {"u_um": 5, "w_um": 6, "dwell_s": 0.1}]
    want = (TablePoint(1.0, 2.0), TablePoint(3.0, 4.0, -200.0), TablePoint(5.0, 6.0, None, 0.1))
    assert parse_points(json.dumps(rows)) == want
    assert parse_points(json.dumps({"points": rows}), "json") == want


def test_the_points_feed_a_spec() -> None:
    pts = parse_points("x_um,y_um\n0,0\n1,1\n")
    spec = ScanSpec("points", (0.5, 0.9), -380.0, line_rate_hz=5.0, points=pts)
    assert len(spec.points) == 2


@pytest.mark.parametrize(
    ("text", "fmt", "match"),
    [
        ("", None, "empty"),
        ("x_um,z_um\n1,2\n", None, "unknown column 'z_um'"),
        ("x_um,y_um\n1,abc\n", None, "row 2, y_um: not a number"),
        ("1,2,3,4,5\n", None, "row 1: expected"),
        ("1\n", None, "row 1: expected"),
        ("1,inf\n", None, "must be finite"),
        ("1,2,0,-1\n", None, "dwell_s must be > 0"),
        ("[1, 2]", None, "point 0: an object or an array"),
        ('[{"x_um": 1}]', None, "point 0: needs x_um and y_um"),
        ('[{"x_um": 1, "y_um": 2, "speed": 3}]', None, "unknown key 'speed'"),
        ('[{"x_um": true, "y_um": 2}]', None, "not a number"),
        ("{", "json", "not JSON"),
        ('{"rows": []}', None, "a JSON table is"),
        ("[]", None, "a table needs"),
    ],
)
def test_bad_tables_name_the_row_and_column(text: str, fmt: str | None, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        parse_points(text, fmt)  # type: ignore[arg-type]
