"""Fault injection of the emulator, set by flags at start or by the ``EMU`` command.

``EMU`` is our own mnemonic (no PI controller has it), sent like any GCS command on the
link or typed into the emulator's terminal:

    EMU LATENCY <s>        add <s> seconds before every answer (0 turns it off)
    EMU DROP [<k>]         send no answer to the next <k> queries (default 1)
    EMU DISCONNECT <n>     close the link on the <n>-th command from now (not executed)
    EMU ERROR <code> [<n>] refuse the <n>-th set command from now (default 1) with <code>
    EMU FREEZE <ch>        input channel <ch> keeps reading its last value
    EMU NAN <ch>           input channel <ch> reads NaN
    EMU CLEAR              every fault off
    EMU?                   the faults armed now, one ``KEY=value`` line each

The flags of ``microstage emulate`` (``--latency-s``, ``--drop-every``,
``--disconnect-after``, ``--force-error``, ``--freeze-channel``, ``--nan-channel``) arm
the same faults at start; ``--drop-every N`` drops every N-th answer for good.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


class FaultSyntaxError(ValueError):
    """An ``EMU`` line that does not parse (the emulator stores GCS error 1 or 24)."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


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
    answers: int = 0  # answers produced so far (for drop_every)

    def apply(self, args: list[str], channels: tuple[str, ...]) -> None:
        """Apply one ``EMU`` command's arguments (raises ``FaultSyntaxError``)."""
        if not args:
            raise FaultSyntaxError(26, "EMU needs a fault name")
        name, rest = args[0].upper(), args[1:]
        if name == "CLEAR":
            self.clear()
        elif name == "LATENCY":
            self.latency_s = _number(rest, 0.0, 60.0)
        elif name == "DROP":
            self.drop_next = int(_number(rest, 1, 1_000_000, default=1))
        elif name == "DISCONNECT":
            self.disconnect_in = int(_number(rest, 1, 1_000_000))
        elif name == "ERROR":
            if not rest:
                raise FaultSyntaxError(26, "EMU ERROR needs a code")
            self.error_code = int(_number(rest[:1], 1, 10_000))
            self.error_in = int(_number(rest[1:], 1, 1_000_000, default=1))
        elif name in ("FREEZE", "NAN"):
            if len(rest) != 1 or rest[0] not in channels:
                raise FaultSyntaxError(15, f"EMU {name} needs one input channel of {channels}")
            (self.frozen if name == "FREEZE" else self.nan).add(rest[0])
        else:
            raise FaultSyntaxError(1, f"unknown fault {name!r}")

    def clear(self) -> None:
        self.latency_s = 0.0
        self.drop_next = self.drop_every = self.disconnect_in = 0
        self.error_code = self.error_in = 0
        self.frozen.clear()
        self.nan.clear()

    def describe(self) -> list[str]:
        return [
            f"LATENCY={self.latency_s:g}",
            f"DROP={self.drop_next}",
            f"DROP_EVERY={self.drop_every}",
            f"DISCONNECT={self.disconnect_in}",
            f"ERROR={self.error_code} {self.error_in if self.error_code else 0}",
            f"FREEZE={','.join(sorted(self.frozen))}",
            f"NAN={','.join(sorted(self.nan))}",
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
