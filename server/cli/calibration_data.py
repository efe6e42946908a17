"""Recorded calibration data: (gauge extensions, probe pose) pairs from a CSV or HDF5 file.

Either file holds six columns named ``COLUMNS``: the gauge extensions l1…l3 (µm) and the
probe pose x (µm), y (µm), γ (µrad), one row per visited point. A CSV has them in its
header (other columns are ignored, lines starting with ``#`` are comments); an HDF5 file
(a run's trace) has them as equal-length 1-D datasets in one group. Every problem is a
ValueError naming the file and what is wrong, for the CLI to print in one line.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import h5py
import numpy as np

from sim.types import FloatArray

L_COLUMNS = ("l1_um", "l2_um", "l3_um")
POSE_COLUMNS = ("x_um", "y_um", "gamma_urad")
COLUMNS = L_COLUMNS + POSE_COLUMNS
_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_MAX_ROWS = 10_000_000


def load_pairs(path: str | Path, group: str | None = None) -> tuple[FloatArray, FloatArray]:
    """(l_um (n, 3), pose (n, 3)) from ``path``, a CSV or HDF5 file (told by its signature)."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            head = f.read(len(_HDF5_SIGNATURE))
    except OSError as exc:
        raise ValueError(f"cannot read {p}: {exc.strerror or exc}") from exc
    if head == _HDF5_SIGNATURE:
        table = _read_hdf5(p, group)
    elif group is not None:
        raise ValueError(f"{p} is not an HDF5 file, so --group does not apply")
    else:
        table = _read_csv(p)
    if len(table) < 1:
        raise ValueError(f"{p} has no data rows")
    if not np.all(np.isfinite(table)):
        raise ValueError(f"{p} has non-finite values")
    return np.ascontiguousarray(table[:, :3]), np.ascontiguousarray(table[:, 3:])


def _read_csv(p: Path) -> FloatArray:
    try:
        with p.open(newline="", encoding="utf-8") as f:
            numbered = [
                (n, line) for n, line in enumerate(f, 1) if not line.lstrip().startswith("#")
            ]
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p} is neither UTF-8 CSV nor HDF5") from exc
    if len(numbered) > _MAX_ROWS:
        raise ValueError(f"{p} has more than {_MAX_ROWS} rows")
    reader = csv.DictReader(line for _, line in numbered)
    try:
        missing = [c for c in COLUMNS if c not in (reader.fieldnames or ())]
        if missing:
            raise ValueError(f"{p}: missing CSV column(s) {', '.join(missing)}")
        # reader.line_num counts the lines it was given; map it back to the file's.
        rows = [_row(p, numbered[reader.line_num - 1][0], r) for r in reader]
    except csv.Error as exc:
        raise ValueError(f"{p}: bad CSV: {exc}") from exc
    return np.array(rows, dtype=np.float64).reshape(-1, len(COLUMNS))


def _row(p: Path, line: int, r: dict[str | None, str | list[str] | None]) -> list[float]:
    out = []
    for c in COLUMNS:
        cell = r.get(c)
        if not isinstance(cell, str) or not cell.strip():
            raise ValueError(f"{p} line {line}: {c} is missing")
        try:
            v = float(cell)
        except ValueError:
            raise ValueError(f"{p} line {line}: {c} is not a number: {cell!r}") from None
        if not math.isfinite(v):
            raise ValueError(f"{p} line {line}: {c} must be a finite number, got {cell!r}")
        out.append(v)
    return out


def _read_hdf5(p: Path, group: str | None) -> FloatArray:
    try:
        with h5py.File(p, "r") as f:
            name = group if group is not None else _find_group(p, f)
            if name not in f or not isinstance(f[name], h5py.Group):
                raise ValueError(f"{p} has no group {name!r}")
            g = f[name]
            missing = [c for c in COLUMNS if not isinstance(g.get(c), h5py.Dataset)]
            if missing:
                raise ValueError(f"{p}: group {name!r} lacks dataset(s) {', '.join(missing)}")
            cols = [np.asarray(g[c][()], dtype=np.float64) for c in COLUMNS]
    except OSError as exc:
        raise ValueError(f"cannot read {p} as HDF5: {exc}") from exc
    if any(c.ndim != 1 or len(c) != len(cols[0]) for c in cols):
        raise ValueError(f"{p}: the datasets {', '.join(COLUMNS)} must be 1-D of equal length")
    return np.column_stack(cols)


def _find_group(p: Path, f: h5py.File) -> str:
    """The one group holding every column; a ValueError if none or several do."""
    found: list[str] = []

    def visit(name: str, obj: object) -> None:
        if isinstance(obj, h5py.Group) and all(c in obj for c in COLUMNS):
            found.append(name)

    visit("/", f)
    f.visititems(visit)
    if not found:
        raise ValueError(f"{p}: no group holds all of {', '.join(COLUMNS)}")
    if len(found) > 1:
        raise ValueError(f"{p}: several groups hold the columns ({', '.join(found)}): give --group")
    return found[0]
