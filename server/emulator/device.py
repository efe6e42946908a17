"""The emulated E-727-class controller: GCS 2.0 commands on the servoed plant.

``execute(line)`` runs one command line and returns its answer lines, or None when it has
none: a set command, or a query that failed. Errors follow the controller's rules: one
stored error code, overwritten by the next, read and cleared by ``ERR?``; an unknown
command or query answers nothing and stores 2; ``MOV`` checks every axis before it moves
any (5 servo off, 61 AutoZero running, 72 an analog input commands it, 7 out of limits);
``STP``, ``HLT`` and #24 stop and store 10. A query with a bad argument answers nothing and
stores its error, like an unknown one (our reading where GCS.md is open). Axes are
``1``-``3``; input channels ``1``-``3`` are the strain gauges, ``4``-``7`` the analog inputs
of an ``.xxxA`` model (``server.emulator.inputs``). What varies between firmwares is in
``Firmware``; the data recorder's commands are in ``server.emulator.recording_commands``.
"""

from __future__ import annotations

import logging
import math
from collections import Counter, deque
from collections.abc import Callable

import numpy as np

from server.emulator import recording_commands, wave_commands
from server.emulator.faults import Faults, FaultSyntaxError
from server.emulator.firmware import AXES, PROBE_CHANNELS, Firmware
from server.emulator.help import hdr_lines, help_lines
from server.emulator.inputs import Inputs
from server.emulator.params import (
    FEEDFORWARD,
    NOTCH_F,
    NOTCH_R,
    SERVO_I,
    SERVO_P,
    ParameterError,
    Parameters,
)
from server.emulator.servo import Servo
from server.emulator.wavegen import BUSY, WaveError, WaveGenerators
from server.gcs.params import ON_TARGET_TOLERANCE, SERVO_CYCLE, SETTLE_WINDOW, SLEW_RATE
from sim.plant import PlantParams, SimulatedStage
from sim.probes import ProbeErrors, ProbeGeometry

log = logging.getLogger(__name__)
CHANNELS = Firmware().channels
IDN = Firmware().identity
COMMAND_LOG = 100_000  # the lines kept in ``received``
__all__ = ["AXES", "CHANNELS", "IDN", "PROBE_CHANNELS", "CommandError", "EmulatedController"]


class CommandError(Exception):
    """A command refused with a GCS error code."""

    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


def _number(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise CommandError(1) from None
    if not math.isfinite(v):
        raise CommandError(1)
    return v


def _ids(args: list[str], valid: tuple[str, ...]) -> list[str]:
    """The axes or channels of a query: all when none is named; each must exist (15)."""
    if not args or (len(args) == 1 and args[0].upper() == "ALL"):
        return list(valid)
    for a in args:
        if a not in valid:
            raise CommandError(15)
    return args


def _pairs(args: list[str]) -> list[tuple[int, str]]:
    """``axis value`` pairs of a set command: at least one (26), whole pairs (24), axes (15)."""
    if not args:
        raise CommandError(26)
    if len(args) % 2:
        raise CommandError(24)
    pairs = list(zip(args[::2], args[1::2], strict=True))
    if any(axis not in AXES for axis, _ in pairs):
        raise CommandError(15)
    return [(int(a) - 1, v) for a, v in pairs]


class EmulatedController:
    """State and command set of the emulated controller; ``servo.lock`` guards it all."""

    def __init__(
        self,
        plant: SimulatedStage | None = None,
        seed: int = 0,
        faults: Faults | None = None,
        probe_geometry: ProbeGeometry | None = None,
        probe_errors: ProbeErrors | None = None,
        servo: Servo | None = None,
        firmware: Firmware | None = None,
    ) -> None:
        self.firmware = fw = firmware if firmware is not None else Firmware()
        if servo is None:
            params = PlantParams(servo_rate_hz=fw.servo_rate_hz)
            servo = Servo(plant if plant is not None else SimulatedStage(params, seed=seed))
        elif plant is not None:
            raise ValueError("give a plant or a servo around one, not both")
        self.servo = servo
        servo.slew_um_per_s[:] = fw.slew_um_per_ms * 1e3
        servo.slew_on = [fw.slew_on] * 3
        self.faults = faults if faults is not None else Faults()
        p = self.plant.params
        self.params = Parameters(
            fw,
            {
                SERVO_CYCLE: 1.0 / servo.rate_hz,
                SERVO_P: p.servo_kp_v_per_um,
                SERVO_I: p.servo_ki_v_per_um_s,
                FEEDFORWARD: 0.0,
                NOTCH_F: p.servo_notch_hz,
                NOTCH_R: p.servo_notch_zeta_zero,
            },
        )
        rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2])
        self.inputs = Inputs(servo, self.faults, self.params, rng, probe_geometry, probe_errors)
        self.recorder = recording_commands.Commands(servo.recorder, fw)
        servo.waves = WaveGenerators(fw.wave_table_points)
        self.waves = wave_commands.Commands(servo, fw.digits)
        self.autozero_done = [fw.autozero_done] * 3
        self._autozero_until = [-math.inf] * 3
        self.error = 0
        self.commands = 0
        self.counts: Counter[str] = Counter()  # commands executed, by mnemonic (#5 as "#5")
        self.received: deque[str] = deque(maxlen=COMMAND_LOG)  # every command line, in order
        self._queries = self._query_table()
        self._sets = self._set_table()
        self._apply_parameters()
        if not fw.servo_on_at_power_up:  # an E-727 powers up in open loop at 0 V
            self.plant.set_servo(False)

    @property
    def plant(self) -> SimulatedStage:
        return self.servo.plant

    def _query_table(self) -> dict[str, Callable[[list[str]], list[str]]]:
        servo, fw = self.servo, self.firmware
        tables: dict[str, Callable[[list[str]], list[str]]] = {
            "*IDN?": lambda a: [fw.identity],
            "ERR?": self._err_q,
            "SAI?": lambda a: list(AXES),
            "CSV?": lambda a: ["2.0"],
            "CCL?": lambda a: ["0"],
            "TSC?": lambda a: [str(len(fw.channels))],
            "TPC?": lambda a: [str(len(AXES))],
            "POS?": self._pos_q,
            "MOV?": lambda a: self._per_axis(a, lambda i: servo.targets[i]),
            "VOL?": self._vol_q,
            "TMN?": lambda a: self._per_axis(a, lambda i: self.plant.stroke.min_um),
            "TMX?": lambda a: self._per_axis(a, lambda i: self.plant.stroke.max_um),
            "ONT?": lambda a: self._flags(a, lambda i: servo.on_target[i]),
            "SVO?": lambda a: self._flags(a, lambda i: bool(self.plant.servo[i] > 0.5)),
            "ATZ?": lambda a: self._flags(a, self._autozeroed),
            "VCO?": lambda a: self._flags(a, lambda i: servo.slew_on[i]),
            "TSP?": self._tsp_q,
            "SPA?": self._spa_q,
            "EMU?": lambda a: self.faults.describe(servo.t_s),
            **self.recorder.queries(self._fmt),
            **self.waves.queries(),
        }
        if fw.has_overflow:
            tables["OVF?"] = lambda a: self._flags(a, self._overflow)
        if fw.has_help:
            tables["HLP?"] = lambda a: help_lines(fw)
        if fw.has_hdr:
            tables["HDR?"] = lambda a: hdr_lines(fw)
        return tables

    def _set_table(self) -> dict[str, Callable[[list[str]], None]]:
        return {
            "MOV": self._mov,
            "SVO": self._svo,
            "STP": self._stp,
            "HLT": self._hlt,
            "SPA": self._spa,
            "VCO": self._vco,
            "ATZ": self._atz,
            "EMU": self._emu,
            **self.recorder.sets(),
            **self.waves.sets(),
        }

    # ----- life -----
    def start(self) -> None:
        self.servo.start()

    def stop(self) -> None:
        self.servo.stop()

    # ----- entry points -----
    def execute(self, line: str) -> list[str] | None:
        """Run one command line; its answer lines, or None (set command, or a failed query)."""
        words = line.split()
        if not words:
            return None
        mnemonic, args = words[0].upper(), words[1:]
        with self.servo.lock:
            self.commands += 1
            self.counts[mnemonic] += 1
            self.received.append(line.strip())
            try:
                return self._dispatch(mnemonic, args)
            except (CommandError, ParameterError, recording_commands.RefusedError,
                    WaveError) as exc:  # fmt: skip
                self.error = exc.code
                log.debug("%r refused with error %d", line, exc.code)
                return None

    def _dispatch(self, mnemonic: str, args: list[str]) -> list[str] | None:
        query = self._queries.get(mnemonic)
        if query is not None:
            self.servo.recorder.on_command(moves=False)
            return query(args)
        setter = self._sets.get(mnemonic)
        if setter is None:
            raise CommandError(2)
        if mnemonic != "EMU":
            forced = self.faults.take_forced_error()
            if forced:
                raise CommandError(forced)
        setter(args)
        if mnemonic != "DRT":  # the DRT that arms a trigger does not fire it
            self.servo.recorder.on_command(moves=mnemonic == "MOV")
        return None

    def execute_byte(self, code: int) -> bytes | None:
        """A single-byte command: #5 moving mask, #7 ready, #9 wave generators, #24 stop."""
        with self.servo.lock:
            self.commands += 1
            self.counts[f"#{code}"] += 1
            self.received.append(f"#{code}")
            if code == 5:
                mask = sum(1 << i for i in range(3) if not self.servo.on_target[i])
                return f"{mask:X}".encode()
            if code == 7:
                return bytes([0xB1])
            if code == 9:
                return f"{self.servo.waves.mask:X}".encode()
            if code == 24:
                self._stop_motion(tuple(range(3)))
                return None
            self.error = 2
            return None

    def _stop_motion(self, axes: tuple[int, ...]) -> None:
        for i in axes:  # a stop ends the axes' wave generators too
            self.servo.waves.generators[i].start_cycle = None
        self.servo.hold_here(axes)
        self.error = 10

    # ----- queries -----
    def _fmt(self, value: float) -> str:
        return f"{value:.{self.firmware.digits - 1}e}" if math.isfinite(value) else "nan"

    def _err_q(self, args: list[str]) -> list[str]:
        code, self.error = self.error, 0
        return [str(code)]

    def _per_axis(self, args: list[str], value: Callable[[int], float]) -> list[str]:
        return [f"{a}={self._fmt(float(value(int(a) - 1)))}" for a in _ids(args, AXES)]

    def _flags(self, args: list[str], value: Callable[[int], bool]) -> list[str]:
        return [f"{a}={int(value(int(a) - 1))}" for a in _ids(args, AXES)]

    def _pos_q(self, args: list[str]) -> list[str]:
        axes = _ids(args, AXES)  # checked before the inputs are read
        values = self.inputs.positions()
        return self._per_axis(axes, lambda i: values[i])

    def _vol_q(self, args: list[str]) -> list[str]:
        axes = _ids(args, AXES)
        top = self.plant.params.voltage_max_v  # a PZT short of stroke saturates there
        volts = [min(v, top) for v in self.servo.volts_v.tolist()]
        return self._per_axis(axes, lambda i: volts[i])

    def _overflow(self, i: int) -> bool:
        """An amplifier at its rail (or past it, for a PZT that lost stroke)."""
        p, v = self.plant.params, float(self.servo.volts_v[i])
        return v >= p.voltage_max_v - 1e-3 or v <= p.voltage_min_v + 1e-3

    def _autozeroed(self, i: int) -> bool:
        if self.servo.t_s >= self._autozero_until[i] > -math.inf:
            self.autozero_done[i], self._autozero_until[i] = True, -math.inf
        return self.autozero_done[i]

    def _tsp_q(self, args: list[str]) -> list[str]:
        values = self.inputs.read(_ids(args, self.firmware.channels))
        return [f"{ch}={self._fmt(v)}" for ch, v in values.items()]

    def _spa_q(self, args: list[str]) -> list[str]:
        if len(args) % 2:
            raise CommandError(24)
        if not args:
            args = [
                x
                for a in AXES
                for p in (SERVO_CYCLE, ON_TARGET_TOLERANCE, SETTLE_WINDOW)
                for x in (a, hex(p))
            ]
        out = []
        for item, text in zip(args[::2], args[1::2], strict=True):
            key = self.params.key(item, text)
            out.append(f"{self.params.echo(*key, text)}={self._fmt(self.params.get(*key))}")
        return out

    # ----- set commands -----
    def _movable(self, i: int) -> None:
        if self.servo.waves.driving(i):
            raise CommandError(BUSY)
        if self.plant.servo[i] < 0.5:
            raise CommandError(5)
        if self.servo.t_s < self._autozero_until[i]:
            raise CommandError(61)
        if i in self.servo.analog_targets:
            raise CommandError(72)

    def _mov(self, args: list[str]) -> None:
        pairs = [(i, _number(v)) for i, v in _pairs(args)]
        for i, _ in pairs:
            self._movable(i)
        s = self.plant.stroke
        if any(not s.min_um <= v <= s.max_um for _, v in pairs):
            raise CommandError(7)  # refused whole: no axis moves
        targets = self.servo.targets.copy()
        for i, v in pairs:
            targets[i] = v
        self.servo.set_targets(targets)

    def _svo(self, args: list[str]) -> None:
        pairs = _pairs(args)
        if self.servo.waves.mask:
            raise CommandError(BUSY)
        if any(v not in ("0", "1") for _, v in pairs):
            raise CommandError(17)
        if any(self.servo.t_s < self._autozero_until[i] for i, _ in pairs):
            raise CommandError(61)
        flags = [bool(self.plant.servo[i] > 0.5) for i in range(3)]
        targets = self.servo.targets.copy()
        s = self.plant.stroke
        for i, v in pairs:
            if v == "1" and not flags[i]:  # closing the loop: hold where the axis is
                targets[i] = min(max(float(self.plant.gauge[i]), s.min_um), s.max_um)
            flags[i] = v == "1"
        self.servo.set_targets(targets, limited=False)
        self.plant.targets[:] = targets
        self.plant.set_servo((flags[0], flags[1], flags[2]))

    def _stp(self, args: list[str]) -> None:
        if args:
            raise CommandError(24)
        self._stop_motion(tuple(range(3)))

    def _hlt(self, args: list[str]) -> None:
        """``HLT [axes]``: stop those axes (all when none is named) where they are; 10."""
        self._stop_motion(tuple(int(a) - 1 for a in _ids(args, AXES)))

    def _vco(self, args: list[str]) -> None:
        pairs = _pairs(args)
        if any(v not in ("0", "1") for _, v in pairs):
            raise CommandError(17)
        for i, v in pairs:
            self.servo.slew_on[i] = v == "1"

    def _atz(self, args: list[str]) -> None:
        """``ATZ [axis low_voltage ...]``: AutoZero, servo off only (79), ``autozero_s`` long;
        the console never sends it (``ATZ?`` says whether it was done)."""
        axes = [i for i, _ in _pairs(args)] if args else [0, 1, 2]
        if any(self.plant.servo[i] > 0.5 for i in axes):
            raise CommandError(79)
        for i in axes:
            self.autozero_done[i] = False
            self._autozero_until[i] = self.servo.t_s + self.firmware.autozero_s

    def _spa(self, args: list[str]) -> None:
        if not args or len(args) % 3:
            raise CommandError(24 if args else 26)
        triples = [
            (*self.params.key(a, p), _number(v)) for a, p, v in zip(*[iter(args)] * 3, strict=True)
        ]
        self.params.set(triples)
        self._apply_parameters()

    def _apply_parameters(self) -> None:
        """The servo follows the parameters: tolerance, settling window, slew-rate limit,
        and the axes an analog input commands."""
        p, s = self.params, self.servo
        s.tolerance_um = p.get("1", ON_TARGET_TOLERANCE)
        s.settle_s = p.get("1", SETTLE_WINDOW)
        s.slew_um_per_s[:] = [p.get(a, SLEW_RATE) * 1e3 for a in AXES]
        s.analog_targets = {}
        for i, axis in enumerate(AXES):
            channel = p.analog_target(axis)
            if channel is not None and channel in self.firmware.channels:
                s.analog_targets[i] = self.inputs.reader(channel)

    def _emu(self, args: list[str]) -> None:
        analog = tuple(c for c in self.firmware.channels if c not in AXES)
        try:
            self.faults.apply(args, self.firmware.channels, self.servo.t_s, analog)
        except FaultSyntaxError as exc:
            raise CommandError(exc.code) from None
        self.servo.stroke_factor[:] = [self.faults.stroke.get(a, 1.0) for a in AXES]
        self.servo.set_stiffness(self.faults.stiffness)
        for axis in self.faults.take_servo_drops():
            flags = [bool(v > 0.5) for v in self.plant.servo]
            flags[int(axis) - 1] = False
            self.plant.set_servo((flags[0], flags[1], flags[2]))
        log.info("fault injection: %s", " ".join(args))
