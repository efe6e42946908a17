"""The emulator's stage faults, the ones a twin run beside the device should find, with the
names scripts rely on: ``EMU DRIFT``, ``EMU GAIN``, ``EMU STROKE``, ``EMU STIFFNESS``,
``EMU SERVO_DROP``; and ``microstage emulate --at SECONDS "EMU ..."``.

The device is driven without its servo thread here: the plant advances by exactly the
cycles a test asks for, so drift and settling are checked against exact controller time.
"""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from server.cli import emulate
from server.emulator import EmulatedController, Firmware
from server.emulator.faults import FaultSyntaxError
from sim.probes import ProbeErrors
from tests.gcs.fixtures import closed_loop

RATE_HZ = Firmware().servo_rate_hz
QUIET = ProbeErrors(noise_um=(0.0, 0.0, 0.0), common_noise_um=0.0)  # exact gaps


def _device(**kw: object) -> EmulatedController:
    device = EmulatedController(seed=0, probe_errors=QUIET, **kw)  # type: ignore[arg-type]
    closed_loop(device)
    return device


def _run(device: EmulatedController, seconds: float) -> None:
    with device.servo.lock:
        device.servo._advance(round(seconds * RATE_HZ))


def _value(device: EmulatedController, query: str) -> float:
    answer = device.execute(query)
    assert answer is not None, device.error
    return float(answer[0].split("=")[1])


def test_drift_moves_one_input_at_its_rate_from_the_command_on() -> None:
    device = _device()
    _run(device, 0.05)
    before, other = _value(device, "TSP? 4"), _value(device, "TSP? 5")
    assert device.execute("EMU DRIFT 4 2.5") is None
    assert device.error == 0
    _run(device, 0.4)
    # The servo's own jitter moves a probe by nanometres; the drift by a micrometre.
    assert _value(device, "TSP? 4") - before == pytest.approx(2.5 * 0.4, abs=0.005)
    assert _value(device, "TSP? 5") == pytest.approx(other, abs=0.005)  # only channel 4
    device.execute("EMU DRIFT 4 0")  # stopping keeps the offset reached
    _run(device, 0.2)
    assert _value(device, "TSP? 4") - before == pytest.approx(1.0, abs=0.005)
    assert "DRIFT=4:0" in (device.execute("EMU?") or [])
    device.execute("EMU CLEAR")
    assert _value(device, "TSP? 4") == pytest.approx(before, abs=0.005)


def test_gain_scales_an_inputs_excursion_from_its_rest_gap() -> None:
    device = _device()
    device.execute("MOV 1 8 2 2 3 5")  # a pose away from rest: probe 5 reads off its gap
    _run(device, 0.3)
    rest = device.inputs.geometry.gaps_um[1]
    plain = _value(device, "TSP? 5")
    assert abs(plain - rest) > 1.0
    device.execute("EMU GAIN 5 1.02")
    # Exact but for the ten digits of the answer (1e-7 µm at a 500 µm gap).
    assert _value(device, "TSP? 5") - rest == pytest.approx(1.02 * (plain - rest), abs=1e-6)
    device.execute("EMU GAIN 5 1")
    assert _value(device, "TSP? 5") == pytest.approx(plain, abs=1e-6)


def test_stroke_loss_needs_more_voltage_for_the_same_position() -> None:
    device, healthy = _device(), _device()
    for d in (device, healthy):
        d.execute("MOV 1 6 2 6 3 6")
    device.execute("EMU STROKE 1 0.95")
    _run(device, 0.3)
    _run(healthy, 0.3)
    assert _value(device, "POS? 1") == pytest.approx(6.0, abs=0.02)  # the servo makes up for it
    assert _value(device, "VOL? 1") == pytest.approx(_value(healthy, "VOL? 1") / 0.95, rel=1e-6)
    assert _value(device, "VOL? 2") == pytest.approx(_value(healthy, "VOL? 2"), rel=1e-9)
    device.execute("EMU STROKE 1 0.05")  # so little stroke left that the amplifier saturates
    assert device.execute("OVF? 1 2") == ["1=1", "2=0"]


def test_stiffness_rebuilds_the_mechanism_and_keeps_its_state() -> None:
    device = _device()
    device.execute("MOV 1 5 2 5 3 5")
    _run(device, 0.3)
    volts, gauge = _value(device, "VOL? 1"), _value(device, "POS? 1")
    old = device.plant
    device.execute("EMU STIFFNESS 2")
    assert device.plant is not old
    assert (device.plant.params.stiffness_n_per_m == 2 * old.params.stiffness_n_per_m).all()
    assert _value(device, "POS? 1") == pytest.approx(gauge, abs=1e-12)  # no jump
    _run(device, 0.3)
    assert _value(device, "POS? 1") == pytest.approx(5.0, abs=0.02)
    assert _value(device, "VOL? 1") > 1.01 * volts  # a stiffer hinge takes more force
    assert "STIFFNESS=2" in (device.execute("EMU?") or [])
    device.execute("EMU CLEAR")
    assert device.servo.stiffness == 1.0


def test_servo_drop_opens_one_loop_and_holds_its_voltage() -> None:
    device = _device()
    device.execute("MOV 1 4 2 4 3 4")
    _run(device, 0.2)
    volts = _value(device, "VOL? 2")
    device.execute("EMU SERVO_DROP 2")
    assert device.execute("SVO? 1 2 3") == ["1=1", "2=0", "3=1"]
    assert _value(device, "VOL? 2") == pytest.approx(volts, abs=1e-9)
    device.execute("MOV 2 5")
    assert device.error == 5  # no moves on an open loop
    device.execute("EMU CLEAR")
    assert device.execute("SVO? 2") == ["2=0"]  # a dropped servo stays off until SVO


@pytest.mark.parametrize(
    ("line", "code"),
    [
        ("EMU DRIFT 9 1", 15),
        ("EMU DRIFT 2 1", 15),  # a gauge, not an analog input
        ("EMU DRIFT 4", 26),
        ("EMU DRIFT 4 1000", 17),
        ("EMU GAIN 5 x", 1),
        ("EMU STROKE 4 0.9", 15),
        ("EMU STROKE 1 1.5", 17),
        ("EMU STIFFNESS", 26),
        ("EMU STIFFNESS 2 3", 24),
        ("EMU SERVO_DROP", 15),
        ("EMU SERVO_DROP 1 2", 24),
    ],
)
def test_bad_stage_fault_lines_store_their_code(line: str, code: int) -> None:
    device = _device()
    assert device.execute(line) is None
    assert device.error == code


def test_drift_needs_analog_inputs() -> None:
    device = _device(firmware=Firmware(analog_inputs=False))
    device.execute("EMU DRIFT 4 1")
    assert device.error == 15


def _at(*pairs: tuple[str, str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    emulate.add_arguments(parser)
    return parser.parse_args([x for at, line in pairs for x in ("--at", at, line)])


def test_at_arguments_are_checked_before_the_emulator_starts() -> None:
    plan = emulate.scheduled(_at(("1.5", "EMU DRIFT 4 0.01"), ("3", "emu servo_drop 2")))
    assert plan == [(1.5, "EMU DRIFT 4 0.01"), (3.0, "emu servo_drop 2")]
    for bad, code in [
        (("x", "EMU CLEAR"), 1),
        (("-1", "EMU CLEAR"), 17),
        (("1", "MOV 1 5"), 1),
        (("1", "EMU GAIN 9 1.1"), 15),
    ]:
        with pytest.raises(FaultSyntaxError) as info:
            emulate.scheduled(_at(bad))
        assert info.value.code == code


CLI = [sys.executable, "-c", "import sys; from server.cli import main; sys.exit(main())"]


def test_emulate_at_arms_the_fault_that_many_seconds_after_start() -> None:
    proc = subprocess.Popen(
        [
            *CLI,
            "emulate",
            "--port",
            "0",
            "--servo-on-at-power-up",
            "--at",
            "0.3",
            "EMU SERVO_DROP 2",
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdin is not None
        assert "listening on" in proc.stdout.readline()
        fired = proc.stdout.readline()
        assert "EMU SERVO_DROP 2 (error 0)" in fired
        at_s = float(fired.split()[1])
        assert 0.2 <= at_s <= 5.0  # the controller's clock when it fired
        proc.stdin.write("SVO? 1 2 3\n")
        proc.stdin.flush()
        assert [proc.stdout.readline().strip() for _ in range(3)] == ["1=1", "2=0", "3=1"]
    finally:
        proc.terminate()
        proc.communicate(timeout=10)


def test_emulate_refuses_a_bad_at_line() -> None:
    run = subprocess.run(
        [*CLI, "emulate", "--at", "1", "EMU STROKE 7 0.9"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2
    assert "axis" in run.stderr
