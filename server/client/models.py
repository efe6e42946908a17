"""What the REST API and ``/ws`` answer, as frozen dataclasses with units in every name.

Parsing is tolerant of fields it does not know (a newer server may add some; they are kept
in ``extra``) and strict about the ones it needs: a missing or mistyped field raises
``ProtocolError`` naming it, rather than surfacing later as a ``KeyError``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, cast

from server.client._json import Json, floats, obj, opt, req, unknown_fields
from server.client.errors import ProtocolError

LoopMode = Literal["open", "closed"]
Axis = Literal["x", "y", "gamma"]
AXES: tuple[Axis, ...] = ("x", "y", "gamma")


@dataclass(frozen=True)
class Pose:
    """The end-effector relative to its rest pose: x, y in µm, rotation γ about z in µrad."""

    x_um: float
    y_um: float
    gamma_urad: float

    @classmethod
    def from_json(cls, value: object, what: str = "pose") -> Pose:
        doc = obj(value, what)
        return cls(
            req(doc, "x_um", float, what),
            req(doc, "y_um", float, what),
            req(doc, "gamma_urad", float, what),
        )

    @classmethod
    def maybe(cls, value: object, what: str) -> Pose | None:
        return None if value is None else cls.from_json(value, what)

    def axis(self, axis: Axis) -> float:
        """The coordinate along ``axis``: µm for x and y, µrad for gamma."""
        return {"x": self.x_um, "y": self.y_um, "gamma": self.gamma_urad}[axis]

    def as_json(self) -> dict[str, float]:
        return {"x_um": self.x_um, "y_um": self.y_um, "gamma_urad": self.gamma_urad}


@dataclass(frozen=True)
class Violation:
    """One actuator a pose would drive past its stroke: 1-based PZT number, in µm."""

    actuator: int
    limit: str
    limit_um: float
    required_um: float

    @classmethod
    def from_json(cls, value: object, what: str = "violation") -> Violation:
        doc = obj(value, what)
        return cls(
            req(doc, "actuator", int, what),
            req(doc, "limit", str, what),
            req(doc, "limit_um", float, what),
            req(doc, "required_um", float, what),
        )


def violations(doc: Json, what: str) -> tuple[Violation, ...]:
    items = doc.get("violations") or []
    if not isinstance(items, list):
        raise ProtocolError(f"{what}.violations: expected a list, got {items!r}")
    return tuple(Violation.from_json(v, f"{what}.violations") for v in items)


@dataclass(frozen=True)
class Actuators:
    """The three PZTs: targets sent to the inner servo, strain gauges, voltages (µm, V)."""

    target_um: tuple[float, ...]
    measured_um: tuple[float, ...]
    voltage_v: tuple[float, ...]
    true_um: tuple[float, ...] | None
    saturated: tuple[bool, ...]
    servo_on: tuple[bool, ...] = (True, True, True)  # a console before servo_on: servoing

    @classmethod
    def from_json(cls, value: object, what: str = "actuators") -> Actuators:
        doc = obj(value, what)
        true_um = None if doc.get("true_um") is None else floats(doc, "true_um", what)
        saturated = tuple(bool(s) for s in req(doc, "saturated", list, what))
        servo = doc.get("servo_on", [True, True, True])
        if not isinstance(servo, list) or len(servo) != 3:
            raise ProtocolError(f"{what}.servo_on: expected a list of 3 booleans, got {servo!r}")
        return cls(
            floats(doc, "target_um", what),
            floats(doc, "measured_um", what),
            floats(doc, "voltage_v", what),
            true_um,
            saturated,
            tuple(bool(v) for v in servo),
        )


_STATE_FIELDS = (
    "t_s", "loop", "setpoint", "measured", "true", "actuators", "on_target",
    "on_target_axes", "moving", "halted", "fault", "connected", "move_id", "owner", "tick",
)  # fmt: skip


@dataclass(frozen=True)
class State:
    """One snapshot of the control loop, as ``GET /api/state`` and ``/ws`` send it.

    ``measured`` is the eddy-current probes' pose; ``true`` the simulator's truth (None on
    hardware); ``on_target`` follows the controller, like PI's ``ONT?``.
    """

    t_s: float
    loop: LoopMode
    setpoint: Pose
    measured: Pose | None
    true: Pose | None
    actuators: Actuators
    on_target: bool
    on_target_axes: Mapping[Axis, bool]
    moving: bool
    halted: bool
    fault: str | None
    connected: bool
    move_id: int
    owner: str | None
    tick: int
    extra: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def from_json(cls, value: object, what: str = "state") -> State:
        doc = obj(value, what)
        loop = req(doc, "loop", str, what)
        if loop not in ("open", "closed"):
            raise ProtocolError(f"{what}.loop: expected 'open' or 'closed', got {loop!r}")
        axes = obj(doc.get("on_target_axes"), f"{what}.on_target_axes")
        return cls(
            t_s=req(doc, "t_s", float, what),
            loop=cast(LoopMode, loop),
            setpoint=Pose.from_json(doc.get("setpoint"), f"{what}.setpoint"),
            measured=Pose.maybe(doc.get("measured"), f"{what}.measured"),
            true=Pose.maybe(doc.get("true"), f"{what}.true"),
            actuators=Actuators.from_json(doc.get("actuators"), f"{what}.actuators"),
            on_target=req(doc, "on_target", bool, what),
            on_target_axes={a: bool(axes.get(a)) for a in AXES},
            moving=req(doc, "moving", bool, what),
            halted=req(doc, "halted", bool, what),
            fault=opt(doc, "fault", str, what),
            connected=req(doc, "connected", bool, what),
            move_id=req(doc, "move_id", int, what),
            owner=opt(doc, "owner", str, what),
            tick=req(doc, "tick", int, what),
            extra=unknown_fields(doc, _STATE_FIELDS),
        )


@dataclass(frozen=True)
class MoveResult:
    """An accepted move or jog: its id, the new setpoint, and with ``wait`` the state there."""

    move_id: int
    setpoint: Pose
    targets_um: tuple[float, ...]
    waited: bool
    state: State | None

    @classmethod
    def from_json(cls, value: object, what: str = "move") -> MoveResult:
        doc = obj(value, what)
        state = doc.get("state")
        return cls(
            move_id=req(doc, "move_id", int, what),
            setpoint=Pose.from_json(doc.get("setpoint"), f"{what}.setpoint"),
            targets_um=floats(doc, "targets_um", what),
            waited=req(doc, "waited", bool, what),
            state=None if state is None else State.from_json(state, f"{what}.state"),
        )


@dataclass(frozen=True)
class CheckResult:
    """A dry run (PI's ``VMO?``): reachable or not, the PZT targets, the limiting PZT."""

    reachable: bool
    pose: Pose
    targets_um: tuple[float, ...]
    limiting: Violation | None
    violations: tuple[Violation, ...]
    message: str

    @classmethod
    def from_json(cls, value: object, what: str = "check") -> CheckResult:
        doc = obj(value, what)
        limiting = doc.get("limiting")
        return cls(
            reachable=req(doc, "reachable", bool, what),
            pose=Pose.from_json(doc.get("pose"), f"{what}.pose"),
            targets_um=floats(doc, "targets_um", what),
            limiting=None if limiting is None else Violation.from_json(limiting, what),
            violations=violations(doc, what),
            message=req(doc, "message", str, what),
        )


@dataclass(frozen=True)
class Ack:
    """The answer of loop, halt, reset and cancel: whether it was done, and what."""

    ok: bool
    message: str

    @classmethod
    def from_json(cls, value: object, what: str = "ack") -> Ack:
        doc = obj(value, what)
        return cls(req(doc, "ok", bool, what), str(doc.get("message", "")))


@dataclass(frozen=True)
class Health:
    """``GET /api/health``: ``status`` is ok, halted, fault or disconnected."""

    status: str
    stage: str
    version: str
    loop_running: bool
    extra: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def from_json(cls, value: object, what: str = "health") -> Health:
        doc = obj(value, what)
        known = ("status", "stage", "version", "loop_running")
        return cls(
            status=req(doc, "status", str, what),
            stage=req(doc, "stage", str, what),
            version=req(doc, "version", str, what),
            loop_running=req(doc, "loop_running", bool, what),
            extra=unknown_fields(doc, known),
        )


@dataclass(frozen=True)
class Event:
    """One entry of the event log as ``/ws`` pushes it: move, halt, run_progress…"""

    seq: int
    wall_s: float
    kind: str
    source: str
    data: Mapping[str, Any]

    @classmethod
    def from_json(cls, value: object, what: str = "event") -> Event:
        doc = obj(value, what)
        return cls(
            seq=req(doc, "seq", int, what),
            wall_s=req(doc, "wall_s", float, what),
            kind=req(doc, "kind", str, what),
            source=str(doc.get("source", "")),
            data=obj(doc.get("data", {}), f"{what}.data"),
        )
