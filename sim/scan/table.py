"""A table of points from CSV or JSON text (an upload), as ``TablePoint``s.

Columns (CSV header names or JSON keys): ``x_um``, ``y_um`` (or ``u_um``, ``w_um``: the
same, the scan frame's coordinates; with centre 0, 0 and no rotation they are the
stage's), optional ``gamma_urad`` and ``dwell_s``. A CSV without a header gives them in
that order, two to four numbers a row; ``#`` starts a comment. JSON is a list of rows,
each an object with those keys or an array in that order, or ``{"points": [...]}``.
Every error names the row and the column.
"""

from __future__ import annotations

import csv
import io
import json
import math
from typing import Any, Literal

from sim.scan.spec import MAX_TABLE_POINTS, TablePoint

TableFormat = Literal["csv", "json"]
_ALIASES = {"x_um": 0, "u_um": 0, "y_um": 1, "w_um": 1, "gamma_urad": 2, "dwell_s": 3}
_NAMES = ("x_um", "y_um", "gamma_urad", "dwell_s")


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise ValueError(f"{where}: not a number: {value!r}")
    try:
        v = float(value)
    except ValueError:
        raise ValueError(f"{where}: not a number: {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{where}: must be finite, got {value!r}")
    return v


def _point(values: list[float | None], where: str) -> TablePoint:
    x, y, g, dwell = (values + [None] * 4)[:4]
    if x is None or y is None:
        raise ValueError(f"{where}: needs x_um and y_um")
    if dwell is not None and not dwell > 0:
        raise ValueError(f"{where}: dwell_s must be > 0, got {dwell}")
    return TablePoint(x, y, g, dwell)


def _columns(header: list[str]) -> list[int]:
    cols = []
    for name in header:
        key = name.strip().lower()
        if key not in _ALIASES:
            raise ValueError(f"unknown column {name.strip()!r}; expected {', '.join(_NAMES)}")
        cols.append(_ALIASES[key])
    if len(set(cols)) != len(cols):
        raise ValueError(f"a column is given twice in {header}")
    return cols


def _from_csv(text: str) -> list[TablePoint]:
    rows = [
        (n, r)
        for n, r in enumerate(csv.reader(io.StringIO(text)), start=1)
        if r and not r[0].lstrip().startswith("#") and any(c.strip() for c in r)
    ]
    if not rows:
        return []
    cols, body = list(range(4)), rows
    first = rows[0][1]
    if any(c.strip() and c.strip().lower() in _ALIASES for c in first):
        cols, body = _columns(first), rows[1:]
    out = []
    for n, row in body:
        cells = list(row)
        if not 2 <= len(cells) <= 4 or len(cells) > len(cols):
            raise ValueError(f"row {n}: expected {min(len(cols), 4)} columns, got {len(cells)}")
        values: list[float | None] = [None] * 4
        for j, c in enumerate(cells):
            if c.strip():
                values[cols[j]] = _number(c.strip(), f"row {n}, {_NAMES[cols[j]]}")
        out.append(_point(values, f"row {n}"))
    return out


def _from_json(text: str) -> list[TablePoint]:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"not JSON: {exc.msg} at line {exc.lineno}") from None
    if isinstance(doc, dict):
        if set(doc) != {"points"}:
            raise ValueError('a JSON table is a list of points or {"points": [...]}')
        doc = doc["points"]
    if not isinstance(doc, list):
        raise ValueError("a JSON table is a list of points")
    out = []
    for n, item in enumerate(doc):
        where = f"point {n}"
        values: list[float | None] = [None] * 4
        if isinstance(item, dict):
            for key, v in item.items():
                if key not in _ALIASES:
                    raise ValueError(f"{where}: unknown key {key!r}; expected {', '.join(_NAMES)}")
                values[_ALIASES[key]] = _number(v, f"{where}, {key}")
        elif isinstance(item, list) and 2 <= len(item) <= 4:
            for j, v in enumerate(item):
                values[j] = _number(v, f"{where}, {_NAMES[j]}")
        else:
            raise ValueError(f"{where}: an object or an array of 2 to 4 numbers, got {item!r}")
        out.append(_point(values, where))
    return out


def parse_points(text: str, fmt: TableFormat | None = None) -> tuple[TablePoint, ...]:
    """The points of a CSV or JSON table (``fmt``; None: JSON if it starts with [ or {)."""
    if not isinstance(text, str):
        raise ValueError("a table is text")
    if not text.strip():
        raise ValueError("the table is empty")
    kind = fmt if fmt is not None else ("json" if text.lstrip()[:1] in "[{" else "csv")
    if kind not in ("csv", "json"):
        raise ValueError(f"format must be csv or json, got {fmt!r}")
    points = _from_json(text) if kind == "json" else _from_csv(text)
    if not 1 <= len(points) <= MAX_TABLE_POINTS:
        raise ValueError(f"a table needs 1…{MAX_TABLE_POINTS} points, got {len(points)}")
    return tuple(points)
