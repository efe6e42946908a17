"""``microstage emulate``: a PI E-727-class controller emulated around the simulated plant.

It listens for one GCS 2.0 client (loopback, port 50000 by default), runs the plant's
servo on the wall clock, and takes fault-injection commands (``EMU ...``, see
``server.emulator.faults``) from its flags, from the link, or typed on its standard input,
where any GCS line can be typed and its answer is printed.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from types import FrameType

from server.emulator import EmulatedController, EmulatorServer, Faults, Servo
from server.emulator.device import CHANNELS
from server.emulator.faults import FaultSyntaxError
from server.settings import is_loopback
from sim.plant import SimulatedStage

NAME = "emulate"
HELP = "emulate a PI E-727-class controller (GCS 2.0 over TCP) around the simulated stage"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=50000, help="TCP port (default 50000)")
    parser.add_argument("--seed", type=int, default=0, help="noise seed of the plant and probes")
    parser.add_argument(
        "--servo-chunk-ms", type=float, default=1.0,
        help="wall-clock step of the servo thread (10 kHz sub-steps inside), default 1 ms",
    )  # fmt: skip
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


def faults_from(args: argparse.Namespace) -> Faults:
    """The faults the flags arm, checked as the ``EMU`` command checks them."""
    f = Faults()
    if args.latency_s:
        f.apply(["LATENCY", str(args.latency_s)], CHANNELS)
    if args.drop_every < 0:
        raise FaultSyntaxError(17, "require --drop-every >= 0")
    f.drop_every = args.drop_every
    if args.disconnect_after:
        f.apply(["DISCONNECT", str(args.disconnect_after)], CHANNELS)
    if args.force_error:
        f.apply(["ERROR", str(args.force_error)], CHANNELS)
    for ch in args.freeze_channel:
        f.apply(["FREEZE", ch], CHANNELS)
    for ch in args.nan_channel:
        f.apply(["NAN", ch], CHANNELS)
    return f


def _console(device: EmulatedController, done: threading.Event) -> None:
    """Lines typed on stdin run as GCS commands; answers are printed."""
    for line in sys.stdin:
        if done.is_set():
            return
        if not line.strip():
            continue
        answer = device.execute(line.strip())
        print("\n".join(answer) if answer is not None else f"(no answer; error {device.error})")


def main(args: argparse.Namespace) -> int:
    try:
        faults = faults_from(args)
    except FaultSyntaxError as exc:
        print(f"microstage emulate: {exc}", file=sys.stderr)
        return 2
    if not 0 <= args.port <= 65535:
        print("microstage emulate: --port must be 0…65535", file=sys.stderr)
        return 2
    if not is_loopback(args.host):
        print(f"microstage emulate: warning: GCS has no authentication; {args.host} is exposed")
    if not 0.1 <= args.servo_chunk_ms <= 50:
        print("microstage emulate: --servo-chunk-ms must be 0.1…50", file=sys.stderr)
        return 2
    plant = SimulatedStage(seed=args.seed)
    servo = Servo(plant, chunk_s=args.servo_chunk_ms * 1e-3)
    device = EmulatedController(seed=args.seed, faults=faults, servo=servo)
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
    print(f"E-727 emulator (GCS 2.0) listening on {args.host}:{server.port}", flush=True)
    threading.Thread(target=_console, args=(device, done), daemon=True).start()
    done.wait()
    server.stop()
    s = device.servo.stats
    busy = 100 * s.busy_s / max(s.cycles / device.servo.rate_hz, 1e-9)
    print(
        f"servo: {s.cycles} cycles in {s.wakes} wakes, max lateness {s.max_late_s * 1e3:.2f} ms, "
        f"dropped {s.dropped_s:.3f} s, busy {busy:.1f} % of one core",
        flush=True,
    )
    return 0
