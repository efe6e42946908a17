"""What the console learns of a controller at connect, in one round trip, and what it refuses.

Every query goes out through ``Connection.probe`` (each followed by ``ERR?`` and the
identity query as a marker), so a command a firmware lacks costs no timeout: it degrades a
feature with a reason (``Degraded``) instead of failing the connect. What makes driving the
stage unsafe is named in words (``Facts.unsafe``): an analog input that commands an axis
(0x06000500) or is mixed into its ``POS?`` (input matrix 0x07000503-0x07000506), and probe
channels the controller does not have (only E-727.xxxA models have analog inputs).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from typing import TypeVar

from server.gcs.connection import Connection, Probed
from server.gcs.errors import GCSError, ProtocolError, controller_error, error_text
from server.gcs.firmware import RecorderHelp, parse_hdr, parse_help
from server.gcs.framing import encode_command, parse_bool, parse_float, parse_int, parse_keyed
from server.gcs.params import (
    ANALOG_TARGET,
    GAUGE_MATRIX,
    INPUT_MATRIX,
    SERVO_CYCLE,
    SLEW_RATE,
    format_param_id,
    parse_spa,
)
from sim.workspace import StrokeRange

log = logging.getLogger(__name__)
SENTINEL = b"*IDN?\n"
T = TypeVar("T")


@dataclass(frozen=True)
class Degraded:
    """A feature the console runs without, and why (the query that went unanswered)."""

    feature: str
    reason: str


@dataclass(frozen=True)
class Facts:
    """A controller as it answered at connect; ``None`` where a query got no answer."""

    identity: str
    axes: tuple[str, ...]
    servo_cycle_s: float
    travel_min_um: dict[str, float]
    travel_max_um: dict[str, float]
    servo_on: dict[str, bool]
    syntax_version: str | None
    commands: tuple[str, ...] | None
    axes_all: tuple[str, ...] | None
    input_channels: int | None
    autozero_done: dict[str, bool] | None
    slew_limited: dict[str, bool] | None
    slew_rate_um_per_ms: dict[str, float] | None
    overflow: dict[str, bool] | None
    recorder: RecorderHelp | None
    record_tables: int
    recorder_counts: bool
    analog_target: dict[str, float]
    input_matrix: dict[str, dict[int, float]]
    missing_probe_channels: tuple[str, ...]
    degraded: tuple[Degraded, ...]
    unsafe: tuple[str, ...]
    notes: tuple[str, ...]

    def stroke(self) -> StrokeRange:
        """The travel every axis allows (``TMN?``/``TMX?``): the narrowest of them, µm."""
        lo, hi = self.travel_min_um, self.travel_max_um
        lo_um, hi_um = max(lo.values()), min(hi.values())
        if len(set(lo.values())) > 1 or len(set(hi.values())) > 1:
            log.warning("axes differ in travel (%s, %s): using %g…%g µm", lo, hi, lo_um, hi_um)
        return StrokeRange(lo_um, hi_um)

    def to_json(self) -> dict[str, object]:
        """The facts as JSON data (string keys, lists), for ``StageInfo.learned``."""
        out = asdict(self)
        out["input_matrix"] = {
            a: {str(k): v for k, v in m.items()} for a, m in self.input_matrix.items()
        }
        if self.recorder is not None:
            out["recorder"] = {
                "options": {str(k): v for k, v in self.recorder.options.items()},
                "triggers": {str(k): v for k, v in self.recorder.triggers.items()},
            }
        data: dict[str, object] = json.loads(json.dumps(out))  # tuples become lists
        return data


def spa_line(item: str, param: int) -> bytes:
    return encode_command("SPA?", [item, format_param_id(param)])


def connect_queries(axes: Sequence[str], probe_channels: Sequence[str]) -> list[bytes]:
    """Every query ``learn`` sends: read-only, one line each, answered or not."""
    ax = list(axes)
    lines = [encode_command(m, ax) for m in ("TMN?", "TMX?", "SVO?", "ATZ?", "VCO?", "OVF?")]
    lines += [b"CSV?\n", b"HLP?\n", b"HDR?\n", b"SAI? ALL\n", b"TSC?\n", b"TNR?\n"]
    lines += [encode_command("DRL?", [1]), spa_line(ax[0], SERVO_CYCLE)]
    lines += [encode_command("TSP?", [c]) for c in probe_channels]
    for item in [*ax, *probe_channels]:
        lines.append(spa_line(item, ANALOG_TARGET))
    for a in ax:
        lines += [spa_line(a, SLEW_RATE), *(spa_line(a, p) for p in INPUT_MATRIX)]
    return lines


def learn(
    link: Connection, identity: list[str], axes: Sequence[str], probe_channels: Sequence[str]
) -> Facts:
    """Ask ``connect_queries`` in one write and read what the controller is (``Facts``)."""
    probed = link.probe(connect_queries(axes, probe_channels), SENTINEL, identity)
    return facts_from({p.command: p for p in probed}, " ".join(identity), axes, probe_channels)


class _Reader:
    """The answers of one probe, read by command text; records what each lack degrades."""

    def __init__(self, probed: Mapping[str, Probed]) -> None:
        self.probed = probed
        self.degraded: list[Degraded] = []

    def get(self, line: bytes, parse: Callable[[list[str]], T], feature: str = "") -> T | None:
        command = line.decode("cp1252").strip()
        p = self.probed.get(command)
        if p is not None and p.ok and p.lines is not None:
            try:
                return parse(list(p.lines))
            except GCSError as exc:
                why = f"{command} answered {list(p.lines)!r}: {exc}"
        elif p is None:
            why = f"{command} was not asked"
        elif p.lines is None:
            why = f"{command} answered nothing (error {p.code}: {error_text(p.code)})"
        else:
            why = f"{command} left error {p.code}: {error_text(p.code)}"
        if not feature:
            raise (
                ProtocolError(why) if p is None or not p.code else controller_error(p.code, command)
            )
        self.degraded.append(Degraded(feature, why))
        return None

    def per_axis(
        self, mnemonic: str, axes: Sequence[str], conv: Callable[[str, str], T], feature: str = ""
    ) -> dict[str, T] | None:
        keys = list(axes)

        def parse(lines: list[str]) -> dict[str, T]:
            return {k: conv(v, f"{mnemonic} {k}") for k, v in parse_keyed(lines, keys).items()}

        return self.get(encode_command(mnemonic, keys), parse, feature)

    def param(self, item: str, param: int, feature: str) -> float | None:
        def parse(lines: list[str]) -> float:
            (value,) = parse_spa(lines, [(item, param)]).values()
            return parse_float(value, f"SPA? {item} {format_param_id(param)}")

        return self.get(spa_line(item, param), parse, feature)


def facts_from(
    probed: Mapping[str, Probed], identity: str, axes: Sequence[str], probe_channels: Sequence[str]
) -> Facts:
    """``Facts`` from the probed answers of ``connect_queries`` (the survey's too)."""
    r = _Reader(probed)
    ax = tuple(axes)
    first = lambda lines: lines[0].strip()  # noqa: E731
    help_lines = r.get(b"HLP?\n", tuple, "command list")
    hdr_lines = r.get(b"HDR?\n", tuple, "record trigger and options from HDR?")
    tables = r.get(b"TNR?\n", lambda ls: parse_int(ls[0], "TNR?"), "controller record")
    counts = r.get(encode_command("DRL?", [1]), first, "controller record")
    matrix, targets = _matrix(r, ax), _analog_targets(r, ax, probe_channels)
    tsp = {c: r.get(encode_command("TSP?", [c]), first, f"probe input {c}") for c in probe_channels}
    missing = tuple(c for c, v in tsp.items() if v is None)
    slew = {a: r.param(a, SLEW_RATE, "slew-rate limit (0x07000200)") for a in ax}
    facts = Facts(
        identity=identity,
        axes=ax,
        servo_cycle_s=_servo_cycle(r, ax[0]),
        travel_min_um=_need(r.per_axis("TMN?", ax, parse_float)),
        travel_max_um=_need(r.per_axis("TMX?", ax, parse_float)),
        servo_on=_need(r.per_axis("SVO?", ax, parse_bool)),
        syntax_version=r.get(b"CSV?\n", first, "syntax version"),
        commands=None if help_lines is None else parse_help(help_lines),
        axes_all=r.get(b"SAI? ALL\n", lambda ls: tuple(x.strip() for x in ls), "all axes"),
        input_channels=r.get(b"TSC?\n", lambda ls: parse_int(ls[0], "TSC?"), "input count"),
        autozero_done=r.per_axis("ATZ?", ax, parse_bool, "AutoZero state (ATZ?)"),
        slew_limited=r.per_axis("VCO?", ax, parse_bool, "slew-rate limiter state (VCO?)"),
        slew_rate_um_per_ms=None
        if None in slew.values()
        else {a: v for a, v in slew.items() if v is not None},
        overflow=r.per_axis("OVF?", ax, parse_bool, "overflow watch (OVF?)"),
        recorder=None if hdr_lines is None else parse_hdr(hdr_lines),
        record_tables=tables if tables is not None and counts is not None else 0,
        recorder_counts=counts is not None,
        analog_target=targets,
        input_matrix=matrix,
        missing_probe_channels=missing,
        degraded=tuple(r.degraded),
        unsafe=(),
        notes=(),
    )
    unsafe, notes = assess(facts)
    return replace(facts, unsafe=unsafe, notes=notes)


def _need(value: T | None) -> T:
    assert value is not None  # _Reader.get raised for a mandatory query
    return value


def _servo_cycle(r: _Reader, axis: str) -> float:
    cycle = r.param(axis, SERVO_CYCLE, "")
    if cycle is None or not cycle > 0:
        raise ProtocolError(f"SPA? {axis} 0x0E000200 (servo cycle) answered {cycle!r}")
    return cycle


def _matrix(r: _Reader, axes: tuple[str, ...]) -> dict[str, dict[int, float]]:
    out: dict[str, dict[int, float]] = {}
    for a in axes:
        row = {k + 1: r.param(a, p, "input matrix check") for k, p in enumerate(INPUT_MATRIX)}
        out[a] = {k: v for k, v in row.items() if v is not None}
    return out


def _analog_targets(r: _Reader, axes: tuple[str, ...], channels: Sequence[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in [*axes, *channels]:
        value = r.param(item, ANALOG_TARGET, "analog target check (0x06000500)")
        if value is not None:
            out[item] = value
    return out


def assess(facts: Facts) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """What makes the stage unsafe to drive from the console (each with how to clear it),
    and what is merely unusual (notes)."""
    unsafe: list[str] = []
    notes: list[str] = []
    clear = "set it to 0 on the controller (SPA or PIMikroMove), then POST /api/reset"
    for item, value in facts.analog_target.items():
        what = "axis" if item in facts.axes else "input"
        if value != 0:
            why = "an analog input commands the axis and overrides MOV"
            unsafe.append(f"parameter 0x06000500 of {what} {item} is {value:g}: {why}; {clear}")
    for k, (axis, row) in enumerate(facts.input_matrix.items(), start=1):
        for channel, value in row.items():
            name = format_param_id(INPUT_MATRIX[channel - 1])
            said = f"parameter {name} of axis {axis} is {value:g}"
            if channel > len(GAUGE_MATRIX) and value != 0:
                why = f"input {channel} is mixed into POS? of axis {axis}"
                unsafe.append(f"{said}: {why}; {clear}")
            elif channel <= len(GAUGE_MATRIX) and value != float(channel == k):
                notes.append(f"{said}: the input matrix is not the identity")
    if facts.missing_probe_channels:
        names = ", ".join(facts.missing_probe_channels)
        unsafe.append(
            f"no analog input on channel(s) {names}: TSP? got no answer there (only "
            "E-727.xxxA models have analog inputs); give the probes' channels with "
            "--gcs-probe-channels (MICROSTAGE_GCS_PROBE_CHANNELS)"
        )
    return tuple(unsafe), tuple(notes)
