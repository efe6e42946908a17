"""A read-only first contact with a controller: every query the console would ask, and more,
with the raw bytes of each answer, then 1 000 timed idle ticks; one JSON report.

A lab runs it (``microstage gcs survey``) before the console ever drives its controller,
and can send the file back: the raw answers become test fixtures. It sends queries only
(``QUERIES`` plus ``connect_queries``, each checked by ``is_query`` before anything goes
out, and the ``ERR?``/``*IDN?`` that ``Connection.probe`` puts behind each): no ``MOV``,
``SVO``, ``SPA``, ``ATZ``, nothing that changes the controller. Unknown commands cost no
timeout (``Connection.probe``). ``docs/gcs.md`` lists the queries.
"""

from __future__ import annotations

import datetime
import statistics
import time
from collections.abc import Sequence

from server.gcs.connection import Connection, Probed
from server.gcs.errors import GCSError, error_text
from server.gcs.firmware import choose_trigger
from server.gcs.framing import ENCODING, SINGLE_BYTES, STOP_BYTE, encode_command
from server.gcs.learn import SENTINEL, Facts, connect_queries, facts_from, spa_line
from server.gcs.params import INPUT_SCALE, ON_TARGET_TOLERANCE, SETTLE_WINDOW
from server.gcs.tick import TickReader, sustainable_rate_hz

SURVEY_VERSION = 1
ALL_CHANNELS = ("1", "2", "3", "4", "5", "6", "7")  # the E-727's inputs: gauges, analog
SERVO_GAINS = (0x07000300, 0x07000301)  # read only: P and I of the servo


def is_query(line: bytes) -> bool:
    """A line that only asks: a mnemonic ending in ``?``, or #5, #7, #9 (not #24)."""
    if len(line) == 1:
        return line[0] in SINGLE_BYTES and line[0] != STOP_BYTE
    words = line.decode(ENCODING, errors="replace").split()
    return (
        bool(words) and words[0].endswith("?") and line.endswith(b"\n") and line.count(b"\n") == 1
    )


def survey_queries(axes: Sequence[str], probe_channels: Sequence[str]) -> list[bytes]:
    """What the survey asks: the connect queries, then the state, every input and the
    parameters the docs name; all checked to be queries."""
    ax = list(axes)
    lines = connect_queries(axes, probe_channels)
    lines += [encode_command(m, ax) for m in ("POS?", "MOV?", "ONT?", "VOL?")]
    lines += [encode_command("TSP?", [c]) for c in ALL_CHANNELS if c not in probe_channels]
    lines += [b"TPC?\n", b"CCL?\n", b"RTR?\n", b"DRC?\n", b"DRT?\n", b"CST?\n"]
    lines += [
        spa_line(a, p) for a in ax for p in (ON_TARGET_TOLERANCE, SETTLE_WINDOW, *SERVO_GAINS)
    ]
    lines += [spa_line(c, p) for c in ALL_CHANNELS[3:] for p in INPUT_SCALE]
    lines += [bytes([5]), bytes([7]), bytes([9])]
    bad = [line for line in lines if not is_query(line)]
    if bad:
        raise ValueError(f"the survey sends queries only, not {bad!r}")
    return lines


def _answer(p: Probed) -> dict[str, object]:
    return {
        "command": p.command,
        "answered": p.lines is not None,
        "error": p.code,
        "error_text": error_text(p.code),
        "raw": p.raw.decode("latin-1"),
        "lines": list(p.lines) if p.lines is not None else None,
    }


def time_ticks(link: Connection, reader: TickReader, ticks: int) -> dict[str, float]:
    """``ticks`` idle ticks back to back, each one pipelined write: their round trips."""
    times = []
    trips = link.round_trips
    for _ in range(ticks):
        t = time.perf_counter()
        reader.parse(link.transact(reader.lines, len(reader.lines)))
        times.append(time.perf_counter() - t)
    times.sort()

    def pick(f: float) -> float:
        return times[min(len(times) - 1, int(f * len(times)))]

    return {
        "ticks": ticks,
        "queries_per_tick": len(reader.lines),
        "round_trips_per_tick": (link.round_trips - trips) / ticks,
        "median_ms": statistics.median(times) * 1e3,
        "p90_ms": pick(0.9) * 1e3,
        "p99_ms": pick(0.99) * 1e3,
        "max_ms": times[-1] * 1e3,
        "ticks_per_s": ticks / sum(times),
    }


def survey(
    host: str,
    port: int,
    timeout_s: float = 2.0,
    probe_channels: Sequence[str] = ("4", "5", "6"),
    ticks: int = 1000,
) -> dict[str, object]:
    """Survey the controller at ``host:port``: the JSON-shaped report (see the module)."""
    if not ticks >= 1:
        raise ValueError("require ticks >= 1")
    link = Connection(host, port, timeout_s)
    started = datetime.datetime.now(datetime.UTC)
    t0 = time.perf_counter()
    link.connect()
    tick: dict[str, float] = {}
    try:
        first, identity, axes = _first_contact(link)
        probed = link.probe(survey_queries(axes, probe_channels), SENTINEL, identity)
        facts, findings = _findings(probed, " ".join(identity), axes, probe_channels)
        if facts is not None:
            reader = TickReader(axes, probe_channels, not facts.missing_probe_channels)
            tick = time_ticks(link, reader, ticks)
            cycle_s = facts.servo_cycle_s
            findings["loop_rate_hz"] = sustainable_rate_hz(tick["p90_ms"] * 1e-3, 1 / cycle_s)
    finally:
        link.close()
    return {
        "survey": {
            "version": SURVEY_VERSION,
            "tool": "microstage gcs survey",
            "address": f"{host}:{port}",
            "started_utc": started.isoformat(),
            "duration_s": time.perf_counter() - t0,
            "raw_encoding": "latin-1: each character is one byte as received",
        },
        "answers": [*first, *(_answer(p) for p in probed)],
        "ticks": tick,
        "findings": findings,
    }


def _first_contact(link: Connection) -> tuple[list[dict[str, object]], list[str], tuple[str, ...]]:
    """``ERR?`` (the stale error, before anything else), ``*IDN?`` and ``SAI?``: their
    answers for the report, the identity (the probe's marker) and the axes."""
    first: list[dict[str, object]] = []
    answers = []
    for line in (b"ERR?\n", b"*IDN?\n", b"SAI?\n"):
        lines = link.query(line)
        answers.append(lines)
        raw = link.last_raw.decode("latin-1")
        first.append({"command": line.decode().strip(), "raw": raw, "lines": lines})
    axes = tuple(a.strip() for a in answers[2] if a.strip())
    return first, answers[1], axes


def _findings(
    probed: list[Probed], identity: str, axes: tuple[str, ...], channels: Sequence[str]
) -> tuple[Facts | None, dict[str, object]]:
    """What the console would learn from these answers, or why it could not connect."""
    by_command = {p.command: p for p in probed}
    unanswered = [p.command for p in probed if p.lines is None]
    try:
        facts = facts_from(by_command, identity, axes, channels)
    except GCSError as exc:
        return None, {"connect_would_fail": str(exc), "unanswered": unanswered}
    out = facts.to_json()
    trigger, why = choose_trigger(facts.recorder)
    out.update(unanswered=unanswered, record_trigger={"trigger": trigger, "why": why})
    return facts, out
