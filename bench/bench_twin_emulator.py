"""The twin beside the emulated E-727, over TCP on the wall clock: alarms in normal operation
and the first alarm after each of issue 27's faults.

Each run starts its own emulator, as a controller is its own machine: ``microstage
emulate`` in a process of its own, whose standard input takes the ``EMU`` commands. Then
a stage service on ``--stage gcs`` against it (loop asked at 500 Hz; the link's round
trips decide what it reaches) in this process, with the collector frozen after start as
the console's stage process does (``server.stage_process.main``): a full collection of
this process paused everything for 15-49 ms, and a reading timed after such a pause
looks like a gauge that followed too little. It makes random moves over the stroke
(holds 0.05-0.5 s) until the twin has calibrated (``twin_calibration_s``, 30 s), then:

- ``--normal MINUTES`` (default 10): goes on moving for that long, in open and then in
  closed loop (a fresh emulator and console each), and prints every alarm and how close
  each test came to its threshold (the largest value/threshold of ``GET /api/twin``'s
  levels, read every 0.25 s). The issue's target: zero alarms in both modes.
- ``--faults``: for each fault, at rest after a settled move, sends its ``EMU`` command
  to the emulator and goes on moving; prints the first alarm (signal, test, estimate) and
  its time after the fault, watched up to 6 s (10 s for a drift), and the first alarm
  naming the expected signal. Targets: drift 5 s, the others 1 s.

Run: ``python bench/bench_twin_emulator.py [--normal MINUTES] [--mode open|closed|both]
[--faults] [--seed N]``. On a machine busy with other work the console's ticks and the
emulator's threads come late as a controller's own processor would not, and the twin
sees readings timed late: run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from server.common.errors import FaultError
from server.common.settings import Settings
from server.stage_process.service import StageService

CALIBRATION_S = 30.0


@dataclass(frozen=True)
class Fault:
    command: str
    expected: str  # the signal the first alarm should name
    target_s: float
    watch_s: float


FAULTS = (
    Fault("EMU DRIFT 5 0.01", "probe_2", 5.0, 10.0),
    Fault("EMU GAIN 5 1.02", "probe_2", 1.0, 6.0),
    Fault("EMU STROKE 1 0.95", "gauge_1", 1.0, 6.0),
    Fault("EMU STIFFNESS 1.1", "stiffness", 1.0, 6.0),
    Fault("EMU SERVO_DROP 2", "gauge_2", 1.0, 6.0),
)


class Emulator:
    """``microstage emulate`` in its own process on a free port; ``execute`` types a line
    on its standard input, as an operator at its console would."""

    def __init__(self, seed: int) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "emulate", "--port", "0", "--seed", str(seed)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
        )  # fmt: skip
        assert self.proc.stdout is not None
        banner = self.proc.stdout.readline()  # "... listening on 127.0.0.1:PORT"
        if "listening on" not in banner:
            self.stop()
            raise SystemExit(f"the emulator did not start: {banner!r}")
        self.port = int(banner.rsplit(":", 1)[1])

    def execute(self, line: str) -> str:
        """Run ``line`` on the emulator; its printed answer ("(no answer; error 0)" for a
        set command that worked)."""
        assert self.proc.stdin is not None
        assert self.proc.stdout is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        return self.proc.stdout.readline().strip()

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


@contextmanager
def console(seed: int) -> Iterator[tuple[Emulator, StageService]]:
    """An emulator and a stage service on it, the twin calibrating."""
    emu = Emulator(seed)
    data = Path(tempfile.mkdtemp(prefix="bench-twin-emu-"))
    settings = Settings(
        stage="gcs", stage_options={"address": f"127.0.0.1:{emu.port}", "timeout_s": 0.5},
        data_dir=data, view3d=False, realtime=False, loop_hz=500,
        twin_calibration_s=CALIBRATION_S,
    )  # fmt: skip
    service = StageService(settings)
    try:
        service.start()
        gc.collect()  # as the stage process: what exists now lives for the run
        gc.freeze()
        yield emu, service
    finally:
        service.stop()
        gc.unfreeze()
        emu.stop()


class Mover:
    """Random moves over the stroke, held 0.05-0.5 s each."""

    def __init__(self, service: StageService, seed: int) -> None:
        self.console = service.console
        self.rng = np.random.default_rng(seed)

    def _pose(self) -> object:
        s = self.console.stage.info.stroke
        ext = self.rng.uniform(s.min_um + 0.5, s.max_um - 0.5, size=3)
        return self.console.loop.pose_at(tuple(ext))

    def step(self) -> None:
        with contextlib.suppress(FaultError):  # halted: the bench reads what it says
            self.console.request_move(self._pose(), "bench")  # type: ignore[arg-type]
        time.sleep(float(self.rng.uniform(0.05, 0.5)))

    def settle(self) -> None:
        move_id = self.console.request_move(self._pose(), "bench")  # type: ignore[arg-type]
        self.console.wait_on_target(move_id, 5.0)

    def until(self, done: Callable[[], bool], timeout_s: float, every: Callable[[], None]) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            every()
            if done():
                return True
            self.step()
        return False


def _calibrated(service: StageService, mover: Mover) -> float:
    t0 = time.monotonic()
    ok = mover.until(lambda: service.twin_status().state == "monitoring", 240.0, lambda: None)
    if not ok:
        raise SystemExit(f"the twin did not calibrate in 240 s: {service.twin_status()}")
    return time.monotonic() - t0


def _alarms(service: StageService) -> list[dict[str, Any]]:
    return [dict(e.data) | {"wall_s": e.wall_s}
            for e in service.events_since(0) if e.kind == "twin_alarm"]  # fmt: skip


def _faults(service: StageService) -> list[dict[str, Any]]:
    """The console's own faults (a dropped servo is one: the backend's SVO? watch)."""
    return [dict(e.data) | {"wall_s": e.wall_s}
            for e in service.events_since(0) if e.kind == "fault"]  # fmt: skip


def normal(mode: str, minutes: float, seed: int) -> None:
    with console(seed) as (_, service):
        mover = Mover(service, seed)
        took = _calibrated(service, mover)
        if mode == "closed":
            service.console.set_mode("closed", "bench")
        worst: dict[str, float] = {}
        next_read = [0.0]

        def read_levels() -> None:
            if time.monotonic() < next_read[0]:
                return
            next_read[0] = time.monotonic() + 0.25
            for lv in service.twin_status().levels:
                if lv.value is not None and lv.threshold:
                    worst[lv.kind] = max(worst.get(lv.kind, 0.0), lv.value / lv.threshold)

        before = len(_alarms(service))
        mover.until(lambda: False, minutes * 60.0, read_levels)
        alarms = _alarms(service)[before:]
        rate = service.console.loop.rate_hz
    closest = ", ".join(f"{k} {v:.2f}" for k, v in sorted(worst.items()))
    print(f"{mode:6s} loop: {minutes:g} min of random moves after calibrating in {took:.0f} s "
          f"(loop {rate:.0f} Hz): {len(alarms)} alarms; closest value/threshold: "
          f"{closest}")  # fmt: skip
    for a in alarms:
        print(f"    alarm {a['signal']} {a['fault']} value {a['value']:.3g} "
              f"threshold {a['threshold']:.3g} at t={a['t_s']:.2f} s")  # fmt: skip


def _after(fault: Fault, seed: int) -> tuple[list[dict[str, Any]], list[dict[str, Any]], float]:
    """The alarms and the console's faults after ``fault`` (injected at rest once
    calibrated), and its wall time."""
    with console(seed) as (emu, service):
        mover = Mover(service, seed)
        _calibrated(service, mover)
        before = len(_alarms(service))
        faults_before = len(_faults(service))
        mover.settle()
        t0 = time.time()
        answer = emu.execute(fault.command)
        if answer != "(no answer; error 0)":
            raise SystemExit(f"{fault.command}: the emulator said {answer!r}")
        time.sleep(0.5)  # at rest, as long as the longest hold of the moves

        def expected_seen() -> bool:
            return any(a["signal"] == fault.expected for a in _alarms(service)[before:])

        mover.until(expected_seen, fault.watch_s - 0.5, lambda: None)
        return _alarms(service)[before:], _faults(service)[faults_before:], t0


def faults(seed: int) -> None:
    print(f"{'EMU command':22s} {'first alarm':28s} {'after':>7s}  {'expected':10s} "
          f"{'named it':>8s}  target")  # fmt: skip
    for fault in FAULTS:
        alarms, console_faults, t0 = _after(fault, seed)
        if not alarms:
            said = "none"
            if console_faults:
                f = console_faults[0]
                said = f"console fault {f['wall_s'] - t0:.3f} s: {f['message'][:60]}"
            print(f"{fault.command:22s} {said}")
            continue
        first = alarms[0]
        right = next((a for a in alarms if a["signal"] == fault.expected), None)
        what = f"{first['signal']} {first['fault']} {first['estimate']:+.3g} {first['unit']}"
        named = f"{right['wall_s'] - t0:6.2f} s" if right is not None else "   never"
        print(f"{fault.command:22s} {what:28s} {first['wall_s'] - t0:6.2f} s  "
              f"{fault.expected:10s} {named}  {fault.target_s:g} s")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--normal", type=float, metavar="MINUTES", default=None)
    parser.add_argument("--faults", action="store_true")
    parser.add_argument("--seed", type=int, default=4)
    parser.add_argument("--mode", choices=("open", "closed", "both"), default="both",
                        help="the loop mode(s) of --normal")  # fmt: skip
    args = parser.parse_args()
    if args.normal is None and not args.faults:
        args.normal = 10.0
    if args.faults:
        faults(args.seed)
    if args.normal is not None:
        for mode in ("open", "closed") if args.mode == "both" else (args.mode,):
            normal(mode, args.normal, args.seed)


if __name__ == "__main__":
    main()
