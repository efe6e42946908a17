"""The answer of ``DRR?``: a ``# KEY = value`` header ending in ``# END_HEADER``, then
rows of whitespace-separated columns, one column per table asked."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from server.gcs.errors import ProtocolError
from server.gcs.framing import parse_float, parse_int
from sim.types import FloatArray

END_HEADER = "END_HEADER"


@dataclass(frozen=True)
class RecordedData:
    """Recorded points: ``values`` has shape (n, tables); ``sample_time_s`` between rows."""

    header: dict[str, str]
    values: FloatArray
    sample_time_s: float
    names: tuple[str, ...]


def _header(lines: list[str]) -> tuple[dict[str, str], int]:
    header: dict[str, str] = {}
    for i, line in enumerate(lines):
        if not line.startswith("#"):
            raise ProtocolError(f"DRR?: header line without '#': {line!r}")
        body = line[1:].strip()
        if body == END_HEADER:
            return header, i + 1
        key, sep, value = body.partition("=")
        if sep:
            header[key.strip()] = value.strip()
    raise ProtocolError("DRR?: no # END_HEADER")


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def parse_drr(lines: list[str], n_tables: int) -> RecordedData:
    """Parse a ``DRR?`` answer of ``n_tables`` columns, checked against its header."""
    header, start = _header(lines)
    dim = parse_int(header.get("DIM", ""), "DRR? DIM")
    ndata = parse_int(header.get("NDATA", ""), "DRR? NDATA")
    if dim != n_tables:
        raise ProtocolError(f"DRR?: asked {n_tables} tables, header says DIM = {dim}")
    rows = [line.split() for line in lines[start:] if line.strip()]
    if len(rows) != ndata or any(len(r) != dim for r in rows):
        raise ProtocolError(f"DRR?: header says {ndata} rows of {dim}, got {len(rows)}")
    try:  # numpy parses the text in C: a chunk is read inside a tick of the loop thread
        values = np.array(rows, dtype=np.float64).reshape(ndata, dim)
    except ValueError:
        bad = next(v for r in rows for v in r if not _is_number(v))
        raise ProtocolError(f"DRR? value: not a number: {bad!r}") from None
    names = tuple(header.get(f"NAME{i}", "") for i in range(dim))
    sample_time_s = parse_float(header.get("SAMPLE_TIME", "nan"), "DRR? SAMPLE_TIME")
    return RecordedData(header, values, sample_time_s, names)
