"""GCS parameter ids (``SPA``/``SPA?``) as numbers, and the ones the console reads.

A controller does not echo an id as it was asked: a real E-727 answers
``SPA? 1 0x0E000200`` with ``1 0xe000200=4.999999874e-05`` (lower case, leading zero
dropped), and EPICS motorPIGCS2 asks in decimal (``SPA? 1 234881536``). An id is therefore
compared as the number it names, whatever its spelling.
"""

from __future__ import annotations

from server.gcs.errors import ProtocolError

SERVO_CYCLE = 0x0E000200  # servo update time, s
ON_TARGET_TOLERANCE = 0x07000900  # axis units (µm)
SETTLE_WINDOW = 0x07000901  # s
SLEW_RATE = 0x07000200  # the target's slew-rate limit (E-727: axis units per ms)
ANALOG_TARGET = 0x06000500  # nonzero: an analog input commands the axis, overriding MOV
INPUT_MATRIX = tuple(range(0x07000500, 0x07000507))  # coefficient of input channel k+1
GAUGE_MATRIX = INPUT_MATRIX[:3]  # the strain-gauge inputs 1-3
PROBE_MATRIX = INPUT_MATRIX[3:]  # analog inputs 4-7: nonzero mixes a probe into POS?
INPUT_SCALE = (0x02000200, 0x02000300)  # an analog input's offset and gain (to µm)


def param_id(text: str) -> int:
    """The number a parameter id names: ``0x0E000200``, ``0xe000200`` or ``234881536``."""
    t = text.strip()
    try:
        return int(t, 16) if t[:2].lower() == "0x" else int(t, 10)
    except ValueError:
        raise ProtocolError(f"not a parameter id: {text!r}") from None


def format_param_id(param: int) -> str:
    """An id as the console sends it: ``0x`` and eight upper-case hex digits."""
    if not 0 <= param <= 0xFFFFFFFF:
        raise ValueError(f"a parameter id is 32 bits, got {param:#x}")
    return f"0x{param:08X}"


def parse_spa_line(line: str) -> tuple[str, int, str]:
    """One ``SPA?`` answer line, ``item id=value``: the item, the id as a number, the value."""
    key, sep, value = line.partition("=")
    item, _, param = key.strip().partition(" ")
    if not sep or not param.strip():
        raise ProtocolError(f"SPA?: expected 'item param=value', got {line!r}")
    return item.strip(), param_id(param), value.strip()


def parse_spa(lines: list[str], asked: list[tuple[str, int]]) -> dict[tuple[str, int], str]:
    """A whole ``SPA?`` answer, checked to name exactly the pairs asked, in order."""
    out: dict[tuple[str, int], str] = {}
    for line in lines:
        item, param, value = parse_spa_line(line)
        out[(item, param)] = value
    if list(out) != asked:
        got = [f"{i} {p:#x}" for i, p in out]
        raise ProtocolError(f"SPA? asked {[f'{i} {p:#x}' for i, p in asked]}, answered {got}")
    return out
