"""``microstage emulate``: a PI E-727-class controller emulated around the simulated plant.

It listens for one GCS 2.0 client (loopback, port 50000 by default), runs the plant's
servo on the wall clock, and takes fault-injection commands (``EMU ...``, see
``server.emulator.faults``) from its flags, from ``--at SECONDS "EMU ..."`` at that time
after start, from the link, or typed on its standard input, where any GCS line can be
typed and its answer is printed. By default it behaves as public records show a real
E-727.3CDA does (``server.emulator.firmware``); the firmware flags switch what varies.
"""

from __future__ import annotations

import argparse
import gc
import signal
import sys
import threading
from types import FrameType

from server.common.settings import is_loopback
from server.emulator import EmulatedController, EmulatorServer, Faults, Firmware, Servo
from server.emulator.faults import FaultSyntaxError, check
from server.emulator.firmware import ANALOG_CHANNELS
from server.gcs.errors import ProtocolError
from server.gcs.params import param_id
from sim.plant import PlantParams, SimulatedStage

NAME = "emulate"
HELP = "emulate a PI E-727-class controller (GCS 2.0 over TCP) around the simulated stage"
_DEFAULT = Firmware()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=50000, help="TCP port (default 50000)")
    parser.add_argument("--seed", type=int, default=0, help="noise seed of the plant and probes")
    parser.add_argument(
        "--servo-chunk-ms",
        type=float,
        default=1.0,
        help="wall-clock step of the servo thread (servo cycles inside), default 1 ms",
    )
    _firmware_arguments(parser.add_argument_group("the firmware (defaults: a real E-727.3CDA)"))
    faults = parser.add_argument_group("fault injection (also: the EMU command)")
    faults.add_argument("--latency-s", type=float, default=0.0, help="delay before every answer")
    faults.add_argument("--drop-every", type=int, default=0, help="drop every N-th answer")
    faults.add_argument(
        "--disconnect-after", type=int, default=0, help="cut the link on the N-th command"
    )
    faults.add_argument(
        "--force-error", type=int, default=0, help="refuse the first set command with CODE"
    )
    faults.add_argument(
        "--freeze-channel", action="append", default=[], help="input channel that freezes"
    )
    faults.add_argument(
        "--nan-channel", action="append", default=[], help="input channel that reads NaN"
    )
    faults.add_argument(
        "--at",
        nargs=2,
        action="append",
        default=[],
        metavar=("SECONDS", "EMU_LINE"),
        help='run an EMU command that many seconds after start, e.g. --at 30 "EMU DRIFT 4 0.01"',
    )


def _firmware_arguments(g: argparse._ArgumentGroup) -> None:
    d = _DEFAULT
    g.add_argument(
        "--servo-rate-hz",
        type=float,
        default=d.servo_rate_hz,
        help=f"servo cycle rate (default {d.servo_rate_hz:g}, the E-727.3CDA's)",
    )
    g.add_argument("--servo-on-at-power-up", action="store_true", help="start in closed loop")
    g.add_argument(
        "--spa-echo",
        choices=("device", "asked"),
        default=d.spa_echo,
        help="SPA? names an id as the E-727 does (0xe000200) or as asked",
    )
    g.add_argument("--digits", type=int, default=d.digits, help="significant digits of numbers")
    g.add_argument(
        "--no-analog-inputs",
        action="store_true",
        help="an E-727 without analog inputs (no channels 4-7)",
    )
    g.add_argument(
        "--triggers",
        default=",".join(map(str, d.triggers)),
        help="DRT trigger sources the firmware has (0,1,2,3,4,6)",
    )
    _firmware_limits(g)


def _firmware_limits(g: argparse._ArgumentGroup) -> None:
    d = _DEFAULT
    g.add_argument("--no-help", action="store_true", help="no HLP? (command list)")
    g.add_argument("--no-hdr", action="store_true", help="no HDR? (recorder options)")
    g.add_argument("--no-overflow", action="store_true", help="no OVF?")
    g.add_argument(
        "--input-line-bytes",
        type=int,
        default=d.input_line_bytes,
        help="a longer command line is refused with error 3",
    )
    g.add_argument(
        "--slew-um-per-ms",
        type=float,
        default=d.slew_um_per_ms,
        help="the slew-rate limit 0x07000200",
    )
    g.add_argument("--no-slew", action="store_true", help="VCO 0 at power-up: no limiter")
    g.add_argument("--autozero-s", type=float, default=d.autozero_s, help="how long ATZ takes")
    g.add_argument("--autozero-done", action="store_true", help="ATZ? answers 1 at power-up")
    g.add_argument(
        "--refuse-reconnect-s",
        type=float,
        default=d.refuse_reconnect_s,
        help="refuse a client this soon after the last link ended",
    )
    g.add_argument(
        "--param",
        nargs=3,
        action="append",
        default=[],
        metavar=("ITEM", "PARAM", "VALUE"),
        help="a parameter at power-up, e.g. --param 2 0x06000500 4",
    )


def firmware_from(args: argparse.Namespace) -> Firmware:
    """The firmware the flags describe; ValueError naming the flag that is wrong."""
    try:
        triggers = tuple(int(t) for t in args.triggers.split(",") if t.strip())
    except ValueError:
        raise ValueError(
            f"--triggers: a comma-separated list of numbers, got {args.triggers!r}"
        ) from None
    params: dict[tuple[str, int], float] = {}
    for item, param, value in args.param:
        try:
            params[(item, param_id(param))] = float(value)
        except (ProtocolError, ValueError):
            raise ValueError(f"--param {item} {param} {value}: not an id and a number") from None
    return Firmware(
        servo_rate_hz=args.servo_rate_hz,
        servo_on_at_power_up=args.servo_on_at_power_up,
        spa_echo=args.spa_echo,
        digits=args.digits,
        analog_inputs=not args.no_analog_inputs,
        triggers=triggers,
        has_help=not args.no_help,
        has_hdr=not args.no_hdr,
        has_overflow=not args.no_overflow,
        input_line_bytes=args.input_line_bytes,
        slew_um_per_ms=args.slew_um_per_ms,
        slew_on=not args.no_slew,
        autozero_s=args.autozero_s,
        autozero_done=args.autozero_done,
        refuse_reconnect_s=args.refuse_reconnect_s,
        parameters=params,
    )


def faults_from(args: argparse.Namespace, firmware: Firmware = _DEFAULT) -> Faults:
    """The faults the flags arm, checked as the ``EMU`` command checks them."""
    f = Faults()
    channels = firmware.channels
    if args.latency_s:
        f.apply(["LATENCY", str(args.latency_s)], channels)
    if args.drop_every < 0:
        raise FaultSyntaxError(17, "require --drop-every >= 0")
    f.drop_every = args.drop_every
    if args.disconnect_after:
        f.apply(["DISCONNECT", str(args.disconnect_after)], channels)
    if args.force_error:
        f.apply(["ERROR", str(args.force_error)], channels)
    for ch in args.freeze_channel:
        f.apply(["FREEZE", ch], channels)
    for ch in args.nan_channel:
        f.apply(["NAN", ch], channels)
    return f


def scheduled(args: argparse.Namespace, firmware: Firmware = _DEFAULT) -> list[tuple[float, str]]:
    """The ``--at`` commands, each checked now: (seconds after start, the EMU line)."""
    analog = ANALOG_CHANNELS if firmware.analog_inputs else ()
    out = []
    for seconds, line in args.at:
        try:
            at_s = float(seconds)
        except ValueError:
            raise FaultSyntaxError(1, f"--at {seconds}: not a number of seconds") from None
        if not 0 <= at_s <= 86_400:
            raise FaultSyntaxError(17, f"--at {seconds}: require 0 <= SECONDS <= 86400")
        words = line.split()
        if not words or words[0].upper() != "EMU":
            raise FaultSyntaxError(1, f"--at {seconds} {line!r}: the command must be EMU ...")
        check(words[1:], firmware.channels, analog)
        out.append((at_s, line))
    return out


def _console(device: EmulatedController, done: threading.Event) -> None:
    """Lines typed on stdin run as GCS commands; answers are printed."""
    for line in sys.stdin:
        if done.is_set():
            return
        if not line.strip():
            continue
        answer = device.execute(line.strip())
        print("\n".join(answer) if answer is not None else f"(no answer; error {device.error})")


def _arm(device: EmulatedController, plan: list[tuple[float, str]]) -> list[threading.Timer]:
    def fire(line: str) -> None:
        device.execute(line)
        print(f"at {device.servo.t_s:.3f} s: {line} (error {device.error})", flush=True)

    timers = [threading.Timer(at_s, fire, (line,)) for at_s, line in plan]
    for t in timers:
        t.daemon = True
        t.start()
    return timers


def _build(args: argparse.Namespace) -> tuple[EmulatedController, list[tuple[float, str]]]:
    """The device the flags describe, and its ``--at`` plan (ValueError names a bad flag)."""
    firmware = firmware_from(args)
    faults = faults_from(args, firmware)
    plan = scheduled(args, firmware)
    if not 0.1 <= args.servo_chunk_ms <= 50:
        raise ValueError("--servo-chunk-ms must be 0.1…50")
    plant = SimulatedStage(PlantParams(servo_rate_hz=firmware.servo_rate_hz), seed=args.seed)
    servo = Servo(plant, chunk_s=args.servo_chunk_ms * 1e-3)
    device = EmulatedController(seed=args.seed, faults=faults, servo=servo, firmware=firmware)
    return device, plan


def main(args: argparse.Namespace) -> int:
    if not 0 <= args.port <= 65535:
        print("microstage emulate: --port must be 0…65535", file=sys.stderr)
        return 2
    try:
        device, plan = _build(args)
    except ValueError as exc:  # FaultSyntaxError is one
        print(f"microstage emulate: {exc}", file=sys.stderr)
        return 2
    if not is_loopback(args.host):
        print(f"microstage emulate: warning: GCS has no authentication; {args.host} is exposed")
    server = EmulatorServer(device, host=args.host, port=args.port)
    try:
        server.start()
    except OSError as exc:
        print(
            f"microstage emulate: cannot listen on {args.host}:{args.port}: {exc}", file=sys.stderr
        )
        return 1
    done = threading.Event()

    def stop(signum: int, frame: FrameType | None) -> None:
        done.set()

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    # A controller has no collector to pause its servo: what exists now (the plant, its
    # kernels, the command tables) lives for the process, out of the collector's sight.
    gc.collect()
    gc.freeze()
    print(f"E-727 emulator (GCS 2.0) listening on {args.host}:{server.port}", flush=True)
    timers = _arm(device, plan)
    threading.Thread(target=_console, args=(device, done), daemon=True).start()
    done.wait()
    for t in timers:
        t.cancel()
    server.stop()
    s = device.servo.stats
    busy = 100 * s.busy_s / max(s.cycles / device.servo.rate_hz, 1e-9)
    print(
        f"servo: {s.cycles} cycles in {s.wakes} wakes, max lateness {s.max_late_s * 1e3:.2f} ms, "
        f"dropped {s.dropped_s:.3f} s, busy {busy:.1f} % of one core",
        flush=True,
    )
    return 0
