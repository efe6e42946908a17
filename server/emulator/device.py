"""The emulated E-727-class controller: GCS 2.0 commands on the servoed plant.

``execute(line)`` runs one command line and returns its answer lines, or None when it has
none: a set command, or a query that failed. Errors follow the controller's rules: one
stored error code, overwritten by the next, read and cleared by ``ERR?``; an unknown
command or query answers nothing and stores 2; ``MOV`` checks every axis before it moves
any (5 servo off, 7 out of limits); ``STP`` and #24 stop and store 10. A query with a bad
argument answers nothing and stores its error, like an unknown one (our reading where
GCS.md is open). Axes are ``1``-``3``; input channels ``1``-``3`` are the strain gauges and
``4``-``6`` the eddy-current probes, read through ``sim.probes`` from the plant's true pose.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable

import numpy as np

from server.emulator.faults import Faults, FaultSyntaxError
from server.emulator.recorder import RecorderError
from server.emulator.servo import Servo
from sim.plant import SimulatedStage
from sim.probes import ProbeErrors, ProbeGeometry
from sim.types import Pose

log = logging.getLogger(__name__)

AXES = ("1", "2", "3")
CHANNELS = ("1", "2", "3", "4", "5", "6")
PROBE_CHANNELS = ("4", "5", "6")
IDN = "(c)2024 microstage emulator of a Physik Instrumente E-727, E-727, EMU0000001, 0.1.0"
SERVO_CYCLE = 0x0E000200
TOLERANCE = 0x07000900
SETTLE = 0x07000901
SLEW = 0x07000200
PROTECTED = frozenset(
    {SERVO_CYCLE, SLEW, 0x07000300, 0x07000301, 0x07030600, 0x08000100, 0x08000101}
)


class CommandError(Exception):
    """A command refused with a GCS error code."""

    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


def _fmt(value: float) -> str:
    return f"{value:.6e}" if math.isfinite(value) else "nan"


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


def _pairs(args: list[str]) -> list[tuple[str, str]]:
    """``axis value`` pairs of a set command: at least one (26), whole pairs (24), axes (15)."""
    if not args:
        raise CommandError(26)
    if len(args) % 2:
        raise CommandError(24)
    pairs = list(zip(args[::2], args[1::2], strict=True))
    for axis, _ in pairs:
        if axis not in AXES:
            raise CommandError(15)
    return pairs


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
    ) -> None:
        if servo is None:
            servo = Servo(plant if plant is not None else SimulatedStage(seed=seed))
        elif plant is not None:
            raise ValueError("give a plant or a servo around one, not both")
        self.servo = servo
        self.plant = self.servo.plant
        self.faults = faults if faults is not None else Faults()
        self.probes = probe_geometry if probe_geometry is not None else ProbeGeometry()
        self.probe_errors = probe_errors if probe_errors is not None else ProbeErrors()
        self._rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2])
        self._last_input: dict[str, float] = {}
        self.error = 0
        self.commands = 0
        self.counts: Counter[str] = Counter()  # commands executed, by mnemonic (#5 as "#5")
        self._queries = self._query_table()
        self._sets = self._set_table()

    def _query_table(self) -> dict[str, Callable[[list[str]], list[str]]]:
        servo, plant = self.servo, self.plant
        return {
            "*IDN?": lambda a: [IDN],
            "ERR?": self._err_q,
            "SAI?": lambda a: list(AXES),
            "POS?": lambda a: self._per_axis(a, lambda i: plant.gauge[i]),
            "MOV?": lambda a: self._per_axis(a, lambda i: servo.targets[i]),
            "VOL?": lambda a: self._per_axis(a, lambda i: plant.volts[i]),
            "TMN?": lambda a: self._per_axis(a, lambda i: plant.stroke.min_um),
            "TMX?": lambda a: self._per_axis(a, lambda i: plant.stroke.max_um),
            "ONT?": lambda a: self._flags(a, lambda i: servo.on_target[i]),
            "SVO?": lambda a: self._flags(a, lambda i: bool(plant.servo[i] > 0.5)),
            "TSP?": self._tsp_q,
            "SPA?": self._spa_q,
            "RTR?": lambda a: [str(servo.recorder.rate_cycles)],
            "TNR?": lambda a: [str(len(servo.recorder.tables))],
            "DRC?": self._drc_q,
            "DRR?": self._drr_q,
            "DRL?": self._drl_q,
            "EMU?": lambda a: self.faults.describe(),
        }

    def _set_table(self) -> dict[str, Callable[[list[str]], None]]:
        return {
            "MOV": self._mov,
            "SVO": self._svo,
            "STP": self._stp,
            "SPA": self._spa,
            "DRC": self._drc,
            "DRT": self._drt,
            "RTR": self._rtr,
            "EMU": self._emu,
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
            try:
                return self._dispatch(mnemonic, args)
            except CommandError as exc:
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
        self.servo.recorder.on_command(moves=mnemonic == "MOV")
        return None

    def execute_byte(self, code: int) -> bytes | None:
        """A single-byte command: #5 moving mask, #7 ready, #9 wave generators, #24 stop."""
        with self.servo.lock:
            self.commands += 1
            self.counts[f"#{code}"] += 1
            if code == 5:
                mask = sum(1 << i for i in range(3) if not self.servo.on_target[i])
                return f"{mask:X}".encode()
            if code == 7:
                return bytes([0xB1])
            if code == 9:
                return b"0"
            if code == 24:
                self._stop_motion()
                return None
            self.error = 2
            return None

    def _stop_motion(self) -> None:
        self.servo.hold_here()
        self.error = 10

    # ----- queries -----
    def _err_q(self, args: list[str]) -> list[str]:
        code, self.error = self.error, 0
        return [str(code)]

    def _per_axis(self, args: list[str], value: Callable[[int], float]) -> list[str]:
        return [f"{a}={_fmt(float(value(int(a) - 1)))}" for a in _ids(args, AXES)]

    def _flags(self, args: list[str], value: Callable[[int], bool]) -> list[str]:
        return [f"{a}={int(value(int(a) - 1))}" for a in _ids(args, AXES)]

    def _tsp_q(self, args: list[str]) -> list[str]:
        channels = _ids(args, CHANNELS)
        probe = self.probe_errors.read(self.probes, Pose(*self.plant.true_pose_array()), self._rng)
        out = []
        for ch in channels:
            i = int(ch) - 1
            value = float(self.plant.gauge[i]) if i < 3 else probe[i - 3]
            if ch in self.faults.frozen:
                value = self._last_input.setdefault(ch, value)
            else:
                self._last_input[ch] = value
            if ch in self.faults.nan:
                value = math.nan
            out.append(f"{ch}={_fmt(value)}")
        return out

    def _param(self, axis: str, param_text: str) -> int:
        if axis not in AXES:
            raise CommandError(15)
        try:
            param = int(param_text, 16)
        except ValueError:
            raise CommandError(1) from None
        if param not in (SERVO_CYCLE, TOLERANCE, SETTLE) and param not in PROTECTED:
            raise CommandError(54)
        return param

    def _param_value(self, param: int) -> float:
        p = self.plant.params
        values = {
            SERVO_CYCLE: 1.0 / self.servo.rate_hz,
            TOLERANCE: self.servo.tolerance_um,
            SETTLE: self.servo.settle_s,
            SLEW: p.slew_v_per_s,
            0x07000300: p.servo_kp_v_per_um,
            0x07000301: p.servo_ki_v_per_um_s,
        }
        return values.get(param, 0.0)

    def _spa_q(self, args: list[str]) -> list[str]:
        if len(args) % 2:
            raise CommandError(24)
        if not args:
            args = [x for a in AXES for p in (SERVO_CYCLE, TOLERANCE, SETTLE) for x in (a, hex(p))]
        out = []
        for axis, text in zip(args[::2], args[1::2], strict=True):
            param = self._param(axis, text)
            out.append(f"{axis} 0x{param:08X}={_fmt(self._param_value(param))}")
        return out

    def _drc_q(self, args: list[str]) -> list[str]:
        rec = self.servo.recorder
        tables = [str(t) for t in range(1, len(rec.tables) + 1)]
        out = []
        for t in _ids(args, tuple(tables)):
            cfg = rec.tables[int(t) - 1]
            out.append(f"{t}={cfg.source} {cfg.option}")
        return out

    def _drl_q(self, args: list[str]) -> list[str]:
        try:
            return self.servo.recorder.recorded([int(a) for a in args])
        except ValueError:
            raise CommandError(1) from None
        except RecorderError as exc:
            raise CommandError(exc.code) from None

    def _drr_q(self, args: list[str]) -> list[str]:
        if len(args) < 3:
            raise CommandError(26)
        try:
            offset, n, *tables = (int(a) for a in args)
            return self.servo.recorder.read(offset, n, tables)
        except ValueError:
            raise CommandError(1) from None
        except RecorderError as exc:
            raise CommandError(exc.code) from None

    # ----- set commands -----
    def _mov(self, args: list[str]) -> None:
        pairs = [(int(a) - 1, _number(v)) for a, v in _pairs(args)]
        for i, _ in pairs:
            if self.plant.servo[i] < 0.5:
                raise CommandError(5)
        s = self.plant.stroke
        if any(not s.min_um <= v <= s.max_um for _, v in pairs):
            raise CommandError(7)  # refused whole: no axis moves
        targets = self.servo.targets.copy()
        for i, v in pairs:
            targets[i] = v
        self.servo.set_targets(targets)

    def _svo(self, args: list[str]) -> None:
        pairs = [(int(a) - 1, v) for a, v in _pairs(args)]
        if any(v not in ("0", "1") for _, v in pairs):
            raise CommandError(17)
        flags = [bool(self.plant.servo[i] > 0.5) for i in range(3)]
        targets = self.servo.targets.copy()
        s = self.plant.stroke
        for i, v in pairs:
            if v == "1" and not flags[i]:  # closing the loop: hold where the axis is
                targets[i] = min(max(float(self.plant.gauge[i]), s.min_um), s.max_um)
            flags[i] = v == "1"
        self.servo.set_targets(targets)
        self.plant.targets = targets.copy()
        self.plant.set_servo((flags[0], flags[1], flags[2]))

    def _stp(self, args: list[str]) -> None:
        if args:
            raise CommandError(24)
        self._stop_motion()

    def _spa(self, args: list[str]) -> None:
        if not args or len(args) % 3:
            raise CommandError(24 if args else 26)
        triples = [
            (self._param(a, p), _number(v)) for a, p, v in zip(*[iter(args)] * 3, strict=True)
        ]
        for param, value in triples:
            if param in PROTECTED:
                raise CommandError(60)
            if not value >= 0:
                raise CommandError(17)
        for param, value in triples:
            if param == TOLERANCE:
                self.servo.tolerance_um = value
            else:
                self.servo.settle_s = value

    def _recorder_ints(self, args: list[str], n: int) -> list[int]:
        if len(args) != n:
            raise CommandError(26 if len(args) < n else 24)
        try:
            return [int(a) for a in args]
        except ValueError:
            raise CommandError(1) from None

    def _drc(self, args: list[str]) -> None:
        if len(args) != 3:
            raise CommandError(26 if len(args) < 3 else 24)
        try:
            self.servo.recorder.configure(int(args[0]), args[1], int(args[2]))
        except ValueError:
            raise CommandError(1) from None
        except RecorderError as exc:
            raise CommandError(exc.code) from None

    def _drt(self, args: list[str]) -> None:
        table, trigger, _value = self._recorder_ints(args, 3)
        try:
            self.servo.recorder.set_trigger(table, trigger)
        except RecorderError as exc:
            raise CommandError(exc.code) from None

    def _rtr(self, args: list[str]) -> None:
        (cycles,) = self._recorder_ints(args, 1)
        try:
            self.servo.recorder.set_rate(cycles)
        except RecorderError as exc:
            raise CommandError(exc.code) from None

    def _emu(self, args: list[str]) -> None:
        try:
            self.faults.apply(args, CHANNELS)
        except FaultSyntaxError as exc:
            raise CommandError(exc.code) from None
        log.info("fault injection: %s", " ".join(args))
