"""What a controller's own help says it can do, and the recorder plan that follows from it.

``HLP?`` lists the commands a firmware has and ``HDR?`` its data recorder's record options
and triggers (E-727 manual: ``#RecordOptions`` and ``#TriggerOptions`` sections of
``N=description`` lines, the help ending in ``end of help``). Their exact text varies by
firmware and was not seen on a device, so both parsers take what they recognise and
return None when they recognise nothing; the raw answer is kept by the survey.

Triggers (``DRT``): 0 default (wave generator), 1 every position-changing command (it
restarts the record at each ``MOV``: with a ``MOV`` per tick, at every tick), 2 the next
command then disarms, 4 at once, 6 the next position-changing command then disarms.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

TRIGGER_NEXT_MOVE = 6  # fires on the next position-changing command, once
TRIGGER_AT_ONCE = 4  # fires at the DRT command itself; a MOV does not restart it
TRIGGER_EVERY_MOVE = 1  # restarts at every MOV: never armed by the console
OPTION_COMMANDED = 1
OPTION_GAUGE = 2
OPTION_VOLTAGE = 7
TOTAL_POINTS = 262_144  # the E-727's recorder memory, shared by its tables (manual p. 66)

_MNEMONIC = re.compile(r"^(\*?[A-Z][A-Z0-9]{2}\??|#\d{1,2})$")
_ENTRY = re.compile(r"^\s*(\d+)\s*=\s*(.*?)\s*$")


def parse_help(lines: list[str] | tuple[str, ...]) -> tuple[str, ...] | None:
    """The mnemonics an ``HLP?`` answer lists (first word of each line), or None."""
    found: list[str] = []
    for line in lines:
        words = line.split()
        if words and _MNEMONIC.match(words[0]) and words[0] not in found:
            found.append(words[0])
    return tuple(found) or None


@dataclass(frozen=True)
class RecorderHelp:
    """``HDR?`` parsed: record option and trigger numbers with the firmware's words."""

    options: dict[int, str]
    triggers: dict[int, str]


def parse_hdr(lines: list[str] | tuple[str, ...]) -> RecorderHelp | None:
    """The record options and triggers of an ``HDR?`` answer, or None if it names neither."""
    sections: dict[str, dict[int, str]] = {"options": {}, "triggers": {}}
    current: dict[int, str] | None = None
    for line in lines:
        text = line.strip()
        if text.startswith("#"):
            name = text.lower().replace(" ", "")
            current = (
                sections["triggers"] if "trigger" in name
                else sections["options"] if "record" in name and "option" in name
                else None
            )  # fmt: skip
            continue
        entry = _ENTRY.match(text)
        if entry is not None and current is not None:
            current[int(entry.group(1))] = entry.group(2)
    if not sections["options"] and not sections["triggers"]:
        return None
    return RecorderHelp(sections["options"], sections["triggers"])


def choose_trigger(help_: RecorderHelp | None) -> tuple[int | None, str]:
    """The trigger to arm a move's record with, and why: one that starts the record once
    and is not restarted by the ``MOV`` of every later tick."""
    if help_ is None or not help_.triggers:
        return TRIGGER_AT_ONCE, "HDR? lists no triggers: 4 (at once) assumed"
    have = help_.triggers
    if TRIGGER_NEXT_MOVE in have:
        return TRIGGER_NEXT_MOVE, f"HDR? lists 6 ({have[6]}): the move's own MOV starts it"
    if TRIGGER_AT_ONCE in have:
        return TRIGGER_AT_ONCE, f"HDR? lists 4 ({have[4]}), not 6: armed just before the MOV"
    listed = ", ".join(str(k) for k in sorted(have))
    return None, f"HDR? lists triggers {listed}: none starts once without restarting at a MOV"


def recordable_options(help_: RecorderHelp | None) -> frozenset[int]:
    """The options the console may record: those ``HDR?`` lists (all three when unknown)."""
    wanted = {OPTION_GAUGE, OPTION_VOLTAGE, OPTION_COMMANDED}
    if help_ is None or not help_.options:
        return frozenset(wanted)
    return frozenset(wanted & set(help_.options))


def record_rate_cycles(servo_rate_hz: float, n_tables: int, longest_s: float) -> int:
    """``RTR``: the fewest servo cycles per point that hold ``longest_s`` in one table's
    share of the memory (``TOTAL_POINTS`` / tables): 10 kHz fills 32 768 points in 3.3 s,
    20 kHz in 1.6 s, so a 2 s record takes every second cycle at 20 kHz."""
    if not (servo_rate_hz > 0 and n_tables > 0 and longest_s > 0):
        raise ValueError("require servo_rate_hz > 0, n_tables > 0 and longest_s > 0")
    per_table = TOTAL_POINTS // n_tables
    return max(1, math.ceil(servo_rate_hz * longest_s / per_table))
