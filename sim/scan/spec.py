"""What a scan is, before it is a path: pattern, frame, lines, points and speed.

One frozen ``ScanSpec`` for every pattern, in the terms qudi, Nanonis and PyMoDAQ define
a scan by (frame, lines, points per line, line rate or pixel time, forward/backward data)
and with the fields the REST body carries. scanspec (what ophyd-async uses) composes
specs from axis primitives (``Line``, ``Spiral``, products, ``~`` to snake, ``Fly``) and
yields frames with lower/mid/upper bounds and gaps, but knows no time base, run-up or
turnaround, nor the stage's rotation γ, which is what following a path on this stage
needs; the path's data frames are given in its terms (``Trajectory.frames``) instead.

Frame: the lines run along u, rotated by ``rotation_deg`` from x (counter-clockwise),
and are stepped along w; the frame is ``size_um`` = (width along u, height along w)
about ``center_um``. γ is held at ``gamma_urad`` or programmed: it changes linearly
across the frame's height by ``gamma_span_urad`` (γ = gamma_urad at the centre). A table
of points is in the same frame (offset by the centre, rotated), its γ per point.

Timing (exactly one of ``line_rate_hz`` and ``pixel_time_s``): a line's period 1/R holds
its data (``data_fraction`` of it, at constant speed) and its turnaround; see
``sim.scan.lines`` and ``sim.scan.curves`` for each pattern.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, Literal, NamedTuple

Pattern = Literal["raster", "snake", "spiral", "lissajous", "points"]
PATTERNS: tuple[Pattern, ...] = ("raster", "snake", "spiral", "lissajous", "points")
# Which directions carry data unless told: a raster's return is a flyback.
_BACKWARD_DATA: dict[Pattern, bool] = {
    "raster": False,
    "snake": True,
    "spiral": False,
    "lissajous": True,
    "points": False,
}
MAX_LINES = 100_000
MAX_POINTS_PER_LINE = 1_000_000
MAX_TABLE_POINTS = 100_000


class TablePoint(NamedTuple):
    """One point of a table: scan-frame u, w (µm), γ (µrad; None: the spec's), dwell
    (s; None: the spec's pixel time)."""

    u_um: float
    w_um: float
    gamma_urad: float | None = None
    dwell_s: float | None = None


def _finite(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return float(value)


def _pair(name: str, value: Any) -> tuple[float, float]:
    if not isinstance(value, tuple | list) or len(value) != 2:
        raise ValueError(f"{name} must be two numbers, got {value!r}")
    return (_finite(f"{name}[0]", value[0]), _finite(f"{name}[1]", value[1]))


def _count(name: str, value: Any, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if not low <= value <= high:
        raise ValueError(f"{name} must be in {low}…{high}, got {value}")
    return value


@dataclass(frozen=True)
class ScanSpec:
    """A scan; construction validates it and names the field and limit of a bad one."""

    pattern: Pattern
    center_um: tuple[float, float]
    gamma_urad: float
    size_um: tuple[float, float] = (10.0, 10.0)
    rotation_deg: float = 0.0
    gamma_span_urad: float = 0.0
    lines: int = 100
    points_per_line: int = 100
    line_rate_hz: float | None = None
    pixel_time_s: float | None = None
    forward_data: bool = True
    backward_data: bool | None = None  # None: the pattern's default (raster, spiral: no)
    data_fraction: float = 0.8  # share of a line's period at constant speed
    points: tuple[TablePoint, ...] = field(default=())

    def __post_init__(self) -> None:
        if self.pattern not in PATTERNS:
            raise ValueError(f"pattern must be one of {PATTERNS}, got {self.pattern!r}")
        set_ = object.__setattr__
        set_(self, "center_um", _pair("center_um", self.center_um))
        set_(self, "size_um", _pair("size_um", self.size_um))
        if min(self.size_um) < 0:
            raise ValueError(f"size_um must be >= 0, got {self.size_um}")
        for name in ("gamma_urad", "rotation_deg", "gamma_span_urad"):
            set_(self, name, _finite(name, getattr(self, name)))
        set_(self, "lines", _count("lines", self.lines, 1, MAX_LINES))
        set_(
            self,
            "points_per_line",
            _count("points_per_line", self.points_per_line, 1, MAX_POINTS_PER_LINE),
        )
        self._check_timing()
        if not 0.05 <= _finite("data_fraction", self.data_fraction) <= 0.95:
            raise ValueError(f"data_fraction must be in 0.05…0.95, got {self.data_fraction}")
        for name in ("forward_data", "backward_data"):
            v = getattr(self, name)
            if not (isinstance(v, bool) or (v is None and name == "backward_data")):
                raise ValueError(f"{name} must be true or false, got {v!r}")
        self._check_pattern()

    def _check_timing(self) -> None:
        given = [n for n in ("line_rate_hz", "pixel_time_s") if getattr(self, n) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of line_rate_hz and pixel_time_s")
        name = given[0]
        if not _finite(name, getattr(self, name)) > 0:
            raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        object.__setattr__(self, name, float(getattr(self, name)))

    def _check_pattern(self) -> None:
        if self.pattern == "points":
            if not 1 <= len(self.points) <= MAX_TABLE_POINTS:
                raise ValueError(f"a points scan needs 1…{MAX_TABLE_POINTS} points")
            pts = tuple(TablePoint(*p) for p in self.points)
            for k, p in enumerate(pts):
                _finite(f"points[{k}].u_um", p.u_um)
                _finite(f"points[{k}].w_um", p.w_um)
                if p.gamma_urad is not None:
                    _finite(f"points[{k}].gamma_urad", p.gamma_urad)
                if p.dwell_s is not None and not _finite(f"points[{k}].dwell_s", p.dwell_s) > 0:
                    raise ValueError(f"points[{k}].dwell_s must be > 0")
            object.__setattr__(self, "points", pts)
        elif self.points:
            raise ValueError(f"points are for the points pattern, not {self.pattern}")
        if self.pattern == "lissajous" and (self.lines < 4 or self.lines % 2):
            raise ValueError(
                f"a Lissajous figure needs an even number of lines >= 4 (each cycle of u is "
                f"two lines), got {self.lines}"
            )
        if self.pattern == "raster" and self.lines >= 2 and self.size_um[1] == 0:
            raise ValueError("several raster lines need size_um[1] > 0 to step across")

    @property
    def backward(self) -> bool:
        """Whether backward passes carry data (the pattern's default unless given)."""
        return _BACKWARD_DATA[self.pattern] if self.backward_data is None else self.backward_data

    def gamma_at(self, w_um: float) -> float:
        """γ (µrad) at frame coordinate w: held, or programmed across the height."""
        h = self.size_um[1]
        return self.gamma_urad + (self.gamma_span_urad * w_um / h if h > 0 else 0.0)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, unit-suffixed keys; ``from_dict`` reads it back."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = (
                [list(p) for p in v]
                if f.name == "points"
                else (list(v) if isinstance(v, tuple) else v)
            )
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ScanSpec:
        """A spec from ``to_dict``'s keys; an unknown key is an error, not ignored."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown scan field(s): {', '.join(unknown)}")
        kw = dict(d)
        for name in ("center_um", "size_um"):
            if name in kw and isinstance(kw[name], list):
                kw[name] = tuple(kw[name])
        if "points" in kw:
            kw["points"] = tuple(TablePoint(*p) for p in kw["points"])
        return cls(**kw)
