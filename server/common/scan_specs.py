"""What a client asks of a scan, as one strict model: the body of ``POST /api/scans``, the
wire's argument to the stage process, the scan's stored parameters alike.

The path's fields are ``sim.scan.ScanSpec``'s (``to_spec`` builds it, and a field it
refuses is a 422 naming the field and its limit); beside them, how the stage follows it
(``loop``, ``feedforward``, ``settle_s``) and whether only to verify (``verify_only``). A
table of points comes as ``points`` (objects) or ``points_text`` (CSV or JSON, as
``sim.scan.parse_points`` reads an upload).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field, model_validator

from server.common.run_specs import MAX_UM, Integral, LoopName, Um, Urad, _Strict
from sim.scan import ScanSpec, TablePoint, parse_points
from sim.scan.spec import MAX_LINES, MAX_POINTS_PER_LINE

Size = Annotated[float, Field(ge=0, le=MAX_UM, allow_inf_nan=False)]
# A table travels in the request body, which the console caps at 64 kB: these bounds keep
# even a table one over them (escaped) under the cap, so it gets its 422, not a 413.
MAX_BODY_POINTS = 500
MAX_TEXT_CHARS = 8_000
# Far beyond what any stage follows (verification then says by how much), near enough
# that a path's durations stay normal floating-point numbers.
LineRate = Annotated[float, Field(ge=1e-3, le=1e5, allow_inf_nan=False)]
PixelTime = Annotated[float, Field(ge=1e-6, le=10, allow_inf_nan=False)]


class ScanPointIn(_Strict):
    """One point of a table, in the scan frame (µm; centre and rotation applied)."""

    x_um: Um
    y_um: Um
    gamma_urad: Urad | None = None
    dwell_s: Annotated[float, Field(ge=1e-6, le=3600, allow_inf_nan=False)] | None = None


class ScanIn(_Strict):
    """A scan: its path (``sim.scan.ScanSpec``'s fields) and how the stage follows it."""

    pattern: Literal["raster", "snake", "spiral", "lissajous", "points"] = "raster"
    center_um: Annotated[list[Um], Field(min_length=2, max_length=2)] = Field(
        default_factory=lambda: [0.52, 0.88]
    )
    gamma_urad: Urad = -382.4  # with center_um: the middle of the workspace (stroke 0-10 µm)
    size_um: Annotated[list[Size], Field(min_length=2, max_length=2)] = Field(
        default_factory=lambda: [10.0, 10.0]
    )
    rotation_deg: Annotated[float, Field(ge=-360, le=360, allow_inf_nan=False)] = 0.0
    gamma_span_urad: Urad = 0.0
    lines: Annotated[int, Field(ge=1, le=MAX_LINES), Integral] = 100
    points_per_line: Annotated[int, Field(ge=1, le=MAX_POINTS_PER_LINE), Integral] = 100
    line_rate_hz: LineRate | None = None
    pixel_time_s: PixelTime | None = None
    forward_data: bool = True
    backward_data: bool | None = None
    data_fraction: Annotated[float, Field(ge=0.05, le=0.95, allow_inf_nan=False)] = 0.8
    points: Annotated[list[ScanPointIn], Field(max_length=MAX_BODY_POINTS)] | None = None
    points_text: Annotated[str, Field(max_length=MAX_TEXT_CHARS)] | None = None
    loop: LoopName = "closed"
    feedforward: bool = True
    settle_s: Annotated[float, Field(ge=0, le=5, allow_inf_nan=False)] = 0.3
    verify_only: bool = False

    @model_validator(mode="after")
    def _a_path(self) -> ScanIn:
        self.to_spec()  # ValueError (a 422) naming the field ScanSpec refuses
        return self

    def table(self) -> tuple[TablePoint, ...]:
        """The table of points, from ``points`` or ``points_text`` (not both)."""
        if self.points is not None and self.points_text is not None:
            raise ValueError("give points or points_text, not both")
        if self.points_text is not None:
            return parse_points(self.points_text)
        return tuple(TablePoint(p.x_um, p.y_um, p.gamma_urad, p.dwell_s) for p in self.points or ())

    def to_spec(self) -> ScanSpec:
        """The path as ``sim.scan`` builds and verifies it."""
        return ScanSpec(
            self.pattern,
            center_um=(self.center_um[0], self.center_um[1]),
            gamma_urad=self.gamma_urad,
            size_um=(self.size_um[0], self.size_um[1]),
            rotation_deg=self.rotation_deg,
            gamma_span_urad=self.gamma_span_urad,
            lines=self.lines,
            points_per_line=self.points_per_line,
            line_rate_hz=self.line_rate_hz,
            pixel_time_s=self.pixel_time_s,
            forward_data=self.forward_data,
            backward_data=self.backward_data,
            data_fraction=self.data_fraction,
            points=self.table(),
        )

    def params(self) -> dict[str, Any]:
        """What the store keeps: the request as given, without ``verify_only``."""
        return self.model_dump(mode="json", exclude={"verify_only"})
