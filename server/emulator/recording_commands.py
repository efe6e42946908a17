"""The data recorder's GCS commands on the emulated controller: ``DRC``, ``DRT``, ``RTR``
and the queries ``DRC?``, ``DRT?``, ``RTR?``, ``TNR?``, ``DRL?``, ``DRR?``. The recorder
itself is ``server.emulator.recorder``; a refusal stores its GCS code as any command's."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from server.emulator.firmware import Firmware
from server.emulator.recorder import DataRecorder, RecorderError

T = TypeVar("T")


class RefusedError(Exception):
    """A recorder command refused with a GCS code (the device stores it)."""

    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


def _ints(args: list[str], n: int | None = None) -> list[int]:
    if n is not None and len(args) != n:
        raise RefusedError(26 if len(args) < n else 24)
    try:
        return [int(a) for a in args]
    except ValueError:
        raise RefusedError(1) from None


class Commands:
    """The recorder's command table, around the servo's ``DataRecorder``."""

    def __init__(self, recorder: DataRecorder, firmware: Firmware) -> None:
        recorder.triggers = firmware.triggers
        recorder.options = firmware.record_options
        recorder.digits = firmware.digits
        self.rec = recorder

    def queries(self, fmt: Callable[[float], str]) -> dict[str, Callable[[list[str]], list[str]]]:
        rec = self.rec
        return {
            "RTR?": lambda a: [str(rec.rate_cycles)],
            "TNR?": lambda a: [str(len(rec.tables))],
            "DRT?": lambda a: [f"{t}={rec.trigger} 0" for t in self._tables(a)],
            "DRC?": lambda a: [
                f"{t}={rec.tables[t - 1].source} {rec.tables[t - 1].option}"
                for t in self._tables(a)
            ],
            "DRL?": lambda a: self._guard(lambda: rec.recorded(_ints(a))),
            "DRR?": self._drr,
        }

    def sets(self) -> dict[str, Callable[[list[str]], None]]:
        return {"DRC": self._drc, "DRT": self._drt, "RTR": self._rtr}

    def _tables(self, args: list[str]) -> list[int]:
        tables = _ints(args) or list(range(1, len(self.rec.tables) + 1))
        if any(not 1 <= t <= len(self.rec.tables) for t in tables):
            raise RefusedError(57)
        return tables

    @staticmethod
    def _guard(call: Callable[[], T]) -> T:
        try:
            return call()
        except RecorderError as exc:
            raise RefusedError(exc.code) from None

    def _drr(self, args: list[str]) -> list[str]:
        if len(args) < 3:
            raise RefusedError(26)
        offset, n, *tables = _ints(args)
        return self._guard(lambda: self.rec.read(offset, n, tables))

    def _drc(self, args: list[str]) -> None:
        if len(args) != 3:
            raise RefusedError(26 if len(args) < 3 else 24)
        table, option = _ints([args[0], args[2]])
        self._guard(lambda: self.rec.configure(table, args[1], option))

    def _drt(self, args: list[str]) -> None:
        table, trigger, _value = _ints(args, 3)
        self._guard(lambda: self.rec.set_trigger(table, trigger))

    def _rtr(self, args: list[str]) -> None:
        (cycles,) = _ints(args, 1)
        self._guard(lambda: self.rec.set_rate(cycles))
