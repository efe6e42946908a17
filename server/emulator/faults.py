"""Fault injection of the emulator, set by flags at start or by the ``EMU`` command.

``EMU`` is our own mnemonic (no PI controller has it), sent like any GCS command on the
link or typed into the emulator's terminal; ``microstage emulate --at S "EMU ..."`` arms
one S seconds after start. The link's faults:

    EMU LATENCY <s>        add <s> seconds before every answer (0 turns it off)
    EMU DROP [<k>]         send no answer to the next <k> queries (default 1)
    EMU DISCONNECT <n>     close the link on the <n>-th command from now (not executed)
    EMU ERROR <code> [<n>] refuse the <n>-th set command from now (default 1) with <code>
    EMU FREEZE <ch>        input channel <ch> keeps reading its last value
    EMU NAN <ch>           input channel <ch> reads NaN

and the stage's, which a model run beside the device (a twin) should find:

    EMU DRIFT <ch> <um_per_s>   analog input <ch> drifts at that rate from now on
    EMU GAIN <ch> <factor>      analog input <ch> reads its excursion from the rest gap
                                <factor> times (a sensitivity error)
    EMU STROKE <axis> <factor>  the PZT of <axis> keeps <factor> of its extension per volt
    EMU STIFFNESS <factor>      every hinge of the mechanism <factor> times as stiff
    EMU SERVO_DROP <axis>       the servo of <axis> switches off, as if by itself

    EMU CLEAR              every fault off (a dropped servo stays off until SVO)
    EMU?                   the faults armed now, one ``KEY=value`` line each
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from server.emulator.firmware import ANALOG_CHANNELS, AXES

_LINK = ("LATENCY", "DROP", "DISCONNECT", "ERROR", "FREEZE", "NAN", "CLEAR")
STAGE_FAULTS = ("DRIFT", "GAIN", "STROKE", "STIFFNESS", "SERVO_DROP")
NAMES = _LINK + STAGE_FAULTS


class FaultSyntaxError(ValueError):
    """An ``EMU`` line that does not parse (the emulator stores its GCS code: 26 missing,
    24 too many, 1 syntax, 17 out of range, 15 no such channel or axis)."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass
class Drift:
    """A drifting input: ``offset_um`` at ``since_s`` on the controller's clock, then
    ``um_per_s`` more each second."""

    um_per_s: float
    since_s: float
    offset_um: float = 0.0

    def at(self, t_s: float) -> float:
        return self.offset_um + self.um_per_s * (t_s - self.since_s)


@dataclass
class Faults:
    """Armed faults; counters count down as commands and answers pass."""

    latency_s: float = 0.0
    drop_next: int = 0
    drop_every: int = 0
    disconnect_in: int = 0  # 0 = off; 1 = on the next command
    error_code: int = 0
    error_in: int = 0
    frozen: set[str] = field(default_factory=set)
    nan: set[str] = field(default_factory=set)
    drift: dict[str, Drift] = field(default_factory=dict)
    gain: dict[str, float] = field(default_factory=dict)
    stroke: dict[str, float] = field(default_factory=dict)
    stiffness: float = 1.0
    servo_drops: list[str] = field(default_factory=list)  # to act on, then forgotten
    answers: int = 0  # answers produced so far (for drop_every)

    def apply(
        self,
        args: list[str],
        channels: tuple[str, ...],
        now_s: float = 0.0,
        analog: tuple[str, ...] = ANALOG_CHANNELS,
    ) -> None:
        """Apply one ``EMU`` command's arguments (raises ``FaultSyntaxError``); ``now_s``
        is the controller's clock (a drift starts there), ``analog`` its analog inputs."""
        name, rest = check(args, channels, analog)
        if name == "CLEAR":
            self.clear()
        elif name == "LATENCY":
            self.latency_s = _number(rest, 0.0, 60.0)
        elif name == "DROP":
            self.drop_next = int(_number(rest, 1, 1_000_000, default=1))
        elif name == "DISCONNECT":
            self.disconnect_in = int(_number(rest, 1, 1_000_000))
        elif name == "ERROR":
            self.error_code = int(_number(rest[:1], 1, 10_000))
            self.error_in = int(_number(rest[1:], 1, 1_000_000, default=1))
        elif name in ("FREEZE", "NAN"):
            (self.frozen if name == "FREEZE" else self.nan).add(rest[0])
        else:
            self._apply_stage(name, rest, now_s)

    def _apply_stage(self, name: str, rest: list[str], now_s: float) -> None:
        if name == "DRIFT":
            old = self.drift.get(rest[0])
            offset = old.at(now_s) if old is not None else 0.0
            self.drift[rest[0]] = Drift(_number(rest[1:], -100.0, 100.0), now_s, offset)
        elif name == "GAIN":
            self.gain[rest[0]] = _number(rest[1:], 0.5, 2.0)
        elif name == "STROKE":
            self.stroke[rest[0]] = _number(rest[1:], 0.05, 1.0)
        elif name == "STIFFNESS":
            self.stiffness = _number(rest, 0.2, 5.0)
        elif name == "SERVO_DROP":
            self.servo_drops.append(rest[0])

    def clear(self) -> None:
        self.latency_s = 0.0
        self.drop_next = self.drop_every = self.disconnect_in = 0
        self.error_code = self.error_in = 0
        self.frozen.clear()
        self.nan.clear()
        self.drift.clear()
        self.gain.clear()
        self.stroke.clear()
        self.stiffness = 1.0

    def describe(self, now_s: float = 0.0) -> list[str]:
        drift = ",".join(f"{c}:{d.um_per_s:g}" for c, d in sorted(self.drift.items()))
        return [
            f"LATENCY={self.latency_s:g}",
            f"DROP={self.drop_next}",
            f"DROP_EVERY={self.drop_every}",
            f"DISCONNECT={self.disconnect_in}",
            f"ERROR={self.error_code} {self.error_in if self.error_code else 0}",
            f"FREEZE={','.join(sorted(self.frozen))}",
            f"NAN={','.join(sorted(self.nan))}",
            f"DRIFT={drift}",
            f"GAIN={','.join(f'{c}:{g:g}' for c, g in sorted(self.gain.items()))}",
            f"STROKE={','.join(f'{a}:{f:g}' for a, f in sorted(self.stroke.items()))}",
            f"STIFFNESS={self.stiffness:g}",
        ]

    # ----- consumed by the emulator -----
    def take_disconnect(self) -> bool:
        """Called per command received: True when this one is to cut the link."""
        if self.disconnect_in == 0:
            return False
        self.disconnect_in -= 1
        return self.disconnect_in == 0

    def take_drop(self) -> bool:
        """Called per answer produced: True when this answer is to be dropped."""
        self.answers += 1
        if self.drop_next > 0:
            self.drop_next -= 1
            return True
        return self.drop_every > 0 and self.answers % self.drop_every == 0

    def take_forced_error(self) -> int:
        """Called per set command: the code to refuse it with, or 0."""
        if self.error_in == 0:
            return 0
        self.error_in -= 1
        if self.error_in:
            return 0
        code, self.error_code = self.error_code, 0
        return code

    def take_servo_drops(self) -> list[str]:
        drops, self.servo_drops = self.servo_drops, []
        return drops

    def probe_reading(self, channel: str, value: float, rest_um: float, t_s: float) -> float:
        """An analog input's reading through its gain error and drift (µm)."""
        g = self.gain.get(channel)
        if g is not None:
            value = rest_um + g * (value - rest_um)
        d = self.drift.get(channel)
        return value if d is None else value + d.at(t_s)


def check(
    args: list[str], channels: tuple[str, ...], analog: tuple[str, ...] = ANALOG_CHANNELS
) -> tuple[str, list[str]]:
    """An ``EMU`` line checked without applying it: its fault name and arguments."""
    if not args:
        raise FaultSyntaxError(26, "EMU needs a fault name")
    name, rest = args[0].upper(), args[1:]
    if name not in NAMES:
        raise FaultSyntaxError(1, f"unknown fault {name!r}; known: {', '.join(NAMES)}")
    where = {
        "FREEZE": channels,
        "NAN": channels,
        "DRIFT": analog,
        "GAIN": analog,
        "STROKE": AXES,
        "SERVO_DROP": AXES,
    }.get(name)
    if where is not None:
        if not rest or rest[0] not in where:
            kind = "axis" if where is AXES else "input channel"
            raise FaultSyntaxError(15, f"EMU {name} needs an {kind} of {', '.join(where)}")
        if name in ("FREEZE", "NAN", "SERVO_DROP") and len(rest) > 1:
            raise FaultSyntaxError(24, f"EMU {name} takes one {rest[0]!r}, no more")
    if name == "ERROR" and not rest:
        raise FaultSyntaxError(26, "EMU ERROR needs a code")
    trial = {
        "LATENCY": (rest, 0.0, 60.0),
        "DRIFT": (rest[1:], -100.0, 100.0),
        "GAIN": (rest[1:], 0.5, 2.0),
        "STROKE": (rest[1:], 0.05, 1.0),
        "STIFFNESS": (rest, 0.2, 5.0),
        "DISCONNECT": (rest, 1, 1_000_000),
    }.get(name)
    if trial is not None:
        _number(*trial)
    return name, rest


def _number(args: list[str], lo: float, hi: float, default: float | None = None) -> float:
    if not args:
        if default is None:
            raise FaultSyntaxError(26, "missing value")
        return default
    if len(args) > 1:
        raise FaultSyntaxError(24, "too many values")
    try:
        v = float(args[0])
    except ValueError:
        raise FaultSyntaxError(1, f"not a number: {args[0]!r}") from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise FaultSyntaxError(17, f"{v:g} outside {lo:g}…{hi:g}")
    return v
