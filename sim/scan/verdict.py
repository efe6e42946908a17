"""What verification answers: where on a path, each peak against its limit, each limit
broken and the time scale that would fix it; ``Verification.to_dict`` is the JSON of
``POST /api/scans`` with ``verify_only``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from sim.scan.limits import ScanLimits, ServoModel
from sim.workspace import StrokeRange

LimitName = Literal[
    "workspace", "voltage", "pzt_velocity", "pzt_acceleration", "amplifier_current", "follow"
]


@dataclass(frozen=True)
class Where:
    """A place on the path: time, its segment (index, kind, line, direction)."""

    t_s: float
    segment: int
    kind: str
    line: int
    direction: str | None

    def describe(self) -> str:
        d = f" {self.direction}" if self.direction else ""
        return f"{self.kind} of line {self.line}{d} at t = {self.t_s:.4f} s"

    def to_dict(self) -> dict[str, Any]:
        return {
            "t_s": self.t_s,
            "segment": self.segment,
            "kind": self.kind,
            "line": self.line,
            "direction": self.direction,
        }


@dataclass(frozen=True)
class Peak:
    """The largest value of one quantity of one element (axis or PZT), with its limit and
    how much of it is used (``ratio``: above 1, broken; for an extension, the share of the
    stroke from the opposite end)."""

    quantity: str  # velocity, acceleration, extension_max, current, follow, ...
    element: str  # x, y, gamma, PZT1 …
    value: float
    unit: str
    limit: float | None
    where: Where
    ratio: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "quantity": self.quantity,
            "element": self.element,
            "value": self.value,
            "unit": self.unit,
            "limit": self.limit,
            "ratio": self.ratio,
            "where": self.where.to_dict(),
        }


@dataclass(frozen=True)
class Violation:
    """A limit broken: which, by what element, where; the time scale that fixes it (None
    when no time scale can)."""

    limit: LimitName
    element: str
    value: float
    limit_value: float
    unit: str
    where: Where
    time_scale: float | None
    message: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "limit": self.limit,
            "element": self.element,
            "value": self.value,
            "limit_value": self.limit_value,
            "unit": self.unit,
            "where": self.where.to_dict(),
            "time_scale": self.time_scale,
            "message": self.message,
        }


@dataclass(frozen=True)
class Verification:
    """The outcome: ``ok`` when nothing is broken; every peak checked, the worst of them
    (largest value / limit), the violations and the time scale that fixes them."""

    ok: bool
    violations: tuple[Violation, ...]
    time_scale: float | None
    peaks: tuple[Peak, ...]
    worst: Peak
    feedforward: bool
    rate_hz: float
    check_rate_hz: float
    duration_s: float
    limits: ScanLimits
    servo: ServoModel
    stroke: StrokeRange

    def to_dict(self) -> dict[str, Any]:
        """What ``POST /api/scans`` with ``verify_only`` answers: JSON-ready."""
        return {
            "ok": self.ok,
            "violations": [v.to_dict() for v in self.violations],
            "time_scale": self.time_scale,
            "worst": self.worst.to_dict(),
            "peaks": [p.to_dict() for p in self.peaks],
            "feedforward": self.feedforward,
            "rate_hz": self.rate_hz,
            "check_rate_hz": self.check_rate_hz,
            "duration_s": self.duration_s,
            "limits": {
                **self.limits.to_dict(),
                "stroke_min_um": self.stroke.min_um,
                "stroke_max_um": self.stroke.max_um,
            },
            "servo": self.servo.to_dict(),
        }
