"""Typed GCS 2.0 commands on one ``Connection``: the subset the console uses.

Each query exists as a ``Query`` (its line and its parser) so a caller can pipeline
several in one transaction (``Controller.batch``) and still get typed values back; the
methods below are the one-query-per-round-trip form of the same thing. Axis and channel
identifiers are strings, as GCS has them (``"1"``, ``"4"``); values are µm, V and s.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Generic, TypeVar

from server.gcs.connection import Connection
from server.gcs.errors import ProtocolError, controller_error
from server.gcs.framing import (
    MOVING_BYTE,
    encode_command,
    parse_bool,
    parse_float,
    parse_hex_mask,
    parse_int,
    parse_keyed,
)
from server.gcs.params import (
    ON_TARGET_TOLERANCE,
    SERVO_CYCLE,
    SETTLE_WINDOW,
    format_param_id,
    param_id,
    parse_spa,
)
from server.gcs.recorder import RecordedData, parse_drr

T = TypeVar("T")
T_co = TypeVar("T_co", covariant=True)

STOPPED = 10  # the error STP, HLT and #24 leave


@dataclass(frozen=True)
class Query(Generic[T_co]):
    """One GCS query line and the parser of its answer."""

    line: bytes
    parse: Callable[[list[str]], T_co]


def _per_key(
    mnemonic: str, keys: Sequence[str], conv: Callable[[str, str], T]
) -> Query[dict[str, T]]:
    if not keys:
        raise ValueError(f"{mnemonic} needs at least one axis or channel")
    ks = [str(k) for k in keys]

    def parse(lines: list[str]) -> dict[str, T]:
        return {k: conv(v, f"{mnemonic} {k}") for k, v in parse_keyed(lines, ks).items()}

    return Query(encode_command(mnemonic, ks), parse)


def positions(axes: Sequence[str]) -> Query[dict[str, float]]:
    """``POS?``: the sensor (strain-gauge) position of each axis, µm."""
    return _per_key("POS?", axes, parse_float)


def targets(axes: Sequence[str]) -> Query[dict[str, float]]:
    """``MOV?``: the target each axis holds, µm."""
    return _per_key("MOV?", axes, parse_float)


def on_target(axes: Sequence[str]) -> Query[dict[str, bool]]:
    """``ONT?``: each axis within its tolerance for its settling window."""
    return _per_key("ONT?", axes, parse_bool)


def servo_state(axes: Sequence[str]) -> Query[dict[str, bool]]:
    """``SVO?``: servo (closed loop on the gauge) on per axis."""
    return _per_key("SVO?", axes, parse_bool)


def travel_min(axes: Sequence[str]) -> Query[dict[str, float]]:
    """``TMN?``: lowest commandable target, µm."""
    return _per_key("TMN?", axes, parse_float)


def travel_max(axes: Sequence[str]) -> Query[dict[str, float]]:
    """``TMX?``: highest commandable target, µm."""
    return _per_key("TMX?", axes, parse_float)


def voltages(axes: Sequence[str]) -> Query[dict[str, float]]:
    """``VOL?``: the piezo voltage of each output, V."""
    return _per_key("VOL?", axes, parse_float)


def overflow(axes: Sequence[str]) -> Query[dict[str, bool]]:
    """``OVF?``: a sensor or amplifier of the axis out of its range."""
    return _per_key("OVF?", axes, parse_bool)


def autozero_done(axes: Sequence[str]) -> Query[dict[str, bool]]:
    """``ATZ?``: AutoZero has been run on the axis."""
    return _per_key("ATZ?", axes, parse_bool)


def slew_limited(axes: Sequence[str]) -> Query[dict[str, bool]]:
    """``VCO?``: the target's slew-rate limiter (0x07000200) acts on the axis."""
    return _per_key("VCO?", axes, parse_bool)


def sensor_values(channels: Sequence[str]) -> Query[dict[str, float]]:
    """``TSP?``: the scaled value of each input channel (our probes: µm; NaN kept)."""
    return _per_key("TSP?", channels, parse_float)


def error_query() -> Query[int]:
    return Query(b"ERR?\n", lambda lines: parse_int(lines[0], "ERR?"))


class Controller:
    """A GCS 2.0 controller on one connection; every method is one round trip."""

    def __init__(self, connection: Connection) -> None:
        self.link = connection

    def ask(self, query: Query[T]) -> T:
        return query.parse(self.link.query(query.line))

    def batch(self, sets: Sequence[bytes], queries: Sequence[Query[object]]) -> list[object]:
        """Set-command lines, then queries, in one write; their parsed answers in order."""
        answers = self.link.transact([*sets, *(q.line for q in queries)], len(queries))
        return [q.parse(a) for q, a in zip(queries, answers, strict=True)]

    # ----- identity and axes -----
    def identify(self) -> str:
        """``*IDN?``: the controller's identification line."""
        return " ".join(self.link.query(b"*IDN?\n")).strip()

    def axes(self) -> tuple[str, ...]:
        """``SAI?``: the axis identifiers."""
        names = tuple(line.strip() for line in self.link.query(b"SAI?\n") if line.strip())
        if not names:
            raise ProtocolError("SAI? named no axis")
        return names

    # ----- motion -----
    def set_servo(self, on: Mapping[str, bool]) -> None:
        """``SVO``: servo on/off per axis (checked with ``ERR?``)."""
        self.link.command("SVO", [x for a, v in on.items() for x in (a, int(v))])

    def move(self, targets_um: Mapping[str, float]) -> None:
        """``MOV``: absolute targets, µm; refused whole (error 7) if any is out of limits."""
        self.link.command("MOV", [x for a, v in targets_um.items() for x in (a, float(v))])

    def stop(self) -> None:
        """``STP``: stop all axes; the error 10 it leaves is read and cleared here."""
        code = parse_int(self.link.transact([b"STP\n", b"ERR?\n"], 1)[0][0], "ERR?")
        if code not in (0, STOPPED):
            raise controller_error(code, "STP")

    def emergency_stop(self) -> None:
        """#24, out of band: sent at once even while another thread waits for an answer."""
        self.link.stop_all()

    def moving(self) -> int:
        """#5: bitmask of the moving axes (bit i = i-th axis of ``SAI?``)."""
        return parse_hex_mask(self.link.single_byte(MOVING_BYTE).decode("cp1252"), "#5")

    def ready(self) -> bool:
        return self.link.ready()

    def error(self) -> int:
        """``ERR?``: the stored error code, cleared by reading it."""
        return self.link.error_code()

    def halt(self, axes: Sequence[str]) -> None:
        """``HLT``: stop these axes; the error 10 it leaves is read and cleared here."""
        line = encode_command("HLT", list(axes))
        code = parse_int(self.link.transact([line, b"ERR?\n"], 1)[0][0], "ERR?")
        if code not in (0, STOPPED):
            raise controller_error(code, line.decode("cp1252").strip())

    # ----- parameters -----
    def parameters(self, pairs: Sequence[tuple[str, int | str]]) -> dict[tuple[str, int], str]:
        """``SPA?``: ``item param`` pairs to their values (text), keyed by the id as a
        number: the controller's echo of an id is compared by value, not spelling."""
        asked = [
            (item, param if isinstance(param, int) else param_id(param)) for item, param in pairs
        ]
        args = [x for item, param in asked for x in (item, format_param_id(param))]
        return parse_spa(self.link.query(encode_command("SPA?", args)), asked)

    def parameter_float(self, axis: str, param: int | str) -> float:
        (value,) = self.parameters([(axis, param)]).values()
        return parse_float(value, f"SPA? {axis} {param}")

    def servo_cycle_s(self, axis: str = "1") -> float:
        return self.parameter_float(axis, SERVO_CYCLE)

    def on_target_tolerance_um(self, axis: str = "1") -> float:
        return self.parameter_float(axis, ON_TARGET_TOLERANCE)

    def settle_window_s(self, axis: str = "1") -> float:
        return self.parameter_float(axis, SETTLE_WINDOW)

    # ----- data recorder -----
    def configure_recorder(self, table: int, source: str, option: int) -> None:
        """``DRC``: record ``option`` (1 target, 2 position, 3 error, 7 voltage) of ``source``."""
        self.link.command("DRC", [table, source, option])

    def recorder_trigger(self, table: int, trigger: int, value: int = 0) -> None:
        """``DRT``: 1 on the next position-changing command, 2 next command, 4 at once."""
        self.link.command("DRT", [table, trigger, value])

    def set_record_rate(self, cycles: int) -> None:
        """``RTR``: record every ``cycles`` servo cycles."""
        self.link.command("RTR", [cycles])

    def record_rate(self) -> int:
        return parse_int(self.link.query(b"RTR?\n")[0], "RTR?")

    def read_recorded(self, offset: int, n: int, tables: Sequence[int]) -> RecordedData:
        """``DRR?``: ``n`` points from ``offset`` (from 1) of each table, with its header."""
        lines = self.link.query(encode_command("DRR?", [offset, n, *tables]))
        return parse_drr(lines, len(tables))
