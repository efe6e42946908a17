"""The wave generator's GCS commands on the emulated controller: ``WAV``, ``WSL``, ``WGC``,
``WTR``, ``WOS``, ``WGO`` and the queries ``GWD?``, ``WSL?``, ``WGC?``, ``WTR?``, ``WOS?``,
``WGO?``, ``WMS?``, ``TWG?``. The generators themselves are ``server.emulator.wavegen``;
the servo follows them (``server.emulator.servo``).

``WGO`` starts a generator on the servo's next cycle; with the recorder's trigger at 0
("default", as the E-727 manual has it: the wave generator starts recording) it starts
the record on that cycle too, its first row taken there, so row i and table point k line
up at i · RTR and k · WTR servo cycles from the start.
"""

from __future__ import annotations

from collections.abc import Callable

from server.emulator.servo import Servo
from server.emulator.wavegen import N_GENERATORS, WaveGenerators


class Commands:
    """The wave generator's command table, around the servo's ``WaveGenerators``."""

    def __init__(self, servo: Servo, digits: int) -> None:
        self.servo = servo
        self.waves: WaveGenerators = servo.waves
        self.digits = digits

    def queries(self) -> dict[str, Callable[[list[str]], list[str]]]:
        w = self.waves
        tables: dict[str, Callable[[list[str]], list[str]]] = {
            "GWD?": lambda a: w.gwd(a, self.digits),
            "WMS?": w.wms,
            "TWG?": lambda a: [str(N_GENERATORS)],
        }
        for name in ("WSL?", "WGC?", "WTR?", "WOS?", "WGO?"):
            tables[name] = lambda a, name=name: w.per_generator(a, name)  # type: ignore[misc]
        return tables

    def sets(self) -> dict[str, Callable[[list[str]], None]]:
        w = self.waves
        return {"WAV": w.wav, "WSL": w.wsl, "WGC": w.wgc, "WTR": w.wtr, "WOS": w.wos,
                "WGO": self._wgo}  # fmt: skip

    def _wgo(self, args: list[str]) -> None:
        servo = self.servo
        started = self.waves.wgo(args, servo.stats.cycles)
        if not started:
            return
        servo.follow_waves()  # the outputs at the start cycle: point 0 of each table
        rec = servo.recorder
        if rec.trigger == 0:
            rec.start()
            rec.sample(servo.targets, servo.plant.gauge, servo.volts_v)
