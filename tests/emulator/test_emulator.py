"""The emulator behaves as public records show a real E-727 does, and each firmware switch
changes what it should: power-up, the slew-rate limiter, AutoZero, the recorder's help and
trigger semantics, analog inputs present or not, the analog target and the input matrix,
the input buffer, a second client and a reconnect. Driven without the servo thread where
time matters (exact controller time), over TCP where the link does."""

from __future__ import annotations

import socket
import time

import pytest

from server.emulator import EmulatedController, EmulatorServer, Firmware
from server.emulator.servo import Servo
from server.gcs.firmware import parse_hdr, parse_help
from server.gcs.params import ANALOG_TARGET, INPUT_MATRIX
from sim.plant import PlantParams, SimulatedStage
from tests.gcs.fixtures import (
    closed_loop,
    raw_socket,
    read_until,
    running_emulator,
    wait_until,
)

RATE_HZ = Firmware().servo_rate_hz


def _run(device: EmulatedController, seconds: float) -> None:
    """Advance the servo by ``seconds`` in 1 ms wakes, as its thread does."""
    with device.servo.lock:
        for _ in range(round(seconds * 1e3)):
            device.servo._advance(round(1e-3 * RATE_HZ))


def _err(device: EmulatedController) -> int:
    """``ERR?``: the stored error, read and cleared."""
    return int((device.execute("ERR?") or ["?"])[0])


def _value(device: EmulatedController, query: str) -> float:
    answer = device.execute(query)
    assert answer is not None, device.error
    return float(answer[0].split("=")[1])


def test_power_up_is_open_loop_at_rest_with_autozero_not_done() -> None:
    device = EmulatedController()
    assert device.execute("SVO? 1 2 3") == ["1=0", "2=0", "3=0"]
    assert device.execute("ATZ? 1 2 3") == ["1=0", "2=0", "3=0"]
    assert device.execute("*IDN?") == [
        "(c)2024 microstage emulator of Physik Instrumente (PI) GmbH & Co. KG, "
        "E-727.3CDA, EMU0000001, 0.2.0"
    ]
    assert device.execute("CSV?") == ["2.0"]
    assert device.execute("SAI? ALL") == ["1", "2", "3"]
    assert device.execute("TSC?") == ["7"]
    on = EmulatedController(firmware=Firmware(servo_on_at_power_up=True, autozero_done=True))
    assert on.execute("SVO? 1 2 3") == ["1=1", "2=1", "3=1"]
    assert on.execute("ATZ? 2") == ["2=1"]


def test_the_slew_rate_limiter_ramps_the_target_the_servo_follows() -> None:
    device = EmulatedController(firmware=Firmware(slew_um_per_ms=0.01))  # 10 µm/s
    closed_loop(device)
    assert device.execute("SPA? 1 0x07000200") == ["1 0x7000200=1.000000000e-02"]
    assert device.execute("VCO? 1 2 3") == ["1=1", "2=1", "3=1"]
    device.execute("MOV 1 5")
    assert _value(device, "MOV? 1") == 5.0  # MOV? is the commanded target
    _run(device, 0.1)
    assert 0.9 < _value(device, "POS? 1") < 1.05  # 10 µm/s for 0.1 s, less servo lag
    assert device.execute("ONT? 1") == ["1=0"]
    device.execute("VCO 1 0")  # the limiter off: the servo takes the target at once
    _run(device, 0.1)
    assert _value(device, "POS? 1") == pytest.approx(5.0, abs=0.02)


def test_autozero_runs_with_the_servo_off_takes_its_time_and_blocks_the_axis() -> None:
    device = EmulatedController(firmware=Firmware(autozero_s=0.2))
    closed_loop(device)
    device.execute("ATZ 1 0")
    assert _err(device) == 79  # not with the servo on
    device.execute("SVO 1 0")
    device.execute("ATZ 1 0")
    assert _err(device) == 0
    device.execute("SVO 1 1")
    assert _err(device) == 61  # not while AutoZero runs
    _run(device, 0.1)
    assert device.execute("ATZ? 1") == ["1=0"]
    _run(device, 0.15)
    assert device.execute("ATZ? 1") == ["1=1"]
    device.execute("SVO 1 1")
    assert _err(device) == 0


def test_hdr_and_hlp_list_what_this_firmware_has() -> None:
    device = EmulatedController()
    hdr = parse_hdr(device.execute("HDR?") or [])
    assert hdr is not None
    assert sorted(hdr.triggers) == [0, 1, 3, 4]  # the E-727's: no 2, no 6
    assert sorted(hdr.options) == [1, 2, 3, 7]
    commands = parse_help(device.execute("HLP?") or [])
    assert commands is not None
    assert {"MOV", "HLT", "OVF?", "ATZ", "HDR?", "#24"} <= set(commands)
    bare = EmulatedController(
        firmware=Firmware(
            has_hdr=False, has_help=False, has_overflow=False, triggers=(0, 1, 2, 3, 4, 6)
        )
    )
    for query in ("HDR?", "HLP?", "OVF? 1"):
        assert bare.execute(query) is None
        assert _err(bare) == 2
    bare.execute("DRT 0 6 0")
    assert _err(bare) == 0


def _recorder(triggers: tuple[int, ...]) -> EmulatedController:
    device = EmulatedController(firmware=Firmware(triggers=triggers))
    closed_loop(device)
    device.execute("DRC 1 1 2")
    return device


def _count(device: EmulatedController) -> int:
    return int((device.execute("DRL? 1") or ["1=?"])[0].split("=")[1])


def test_trigger_1_restarts_the_record_at_every_mov() -> None:
    device = _recorder((0, 1, 4))
    device.execute("DRT 0 1 0")
    device.execute("MOV 1 1")
    _run(device, 0.01)
    first = _count(device)
    assert first > 100
    device.execute("MOV 1 1.1")  # a MOV per tick, as closed loop sends
    _run(device, 0.001)
    assert _count(device) < first  # started again: the first move's record is gone


@pytest.mark.parametrize(("trigger", "fires_on"), [(6, "MOV 1 1"), (2, "POS? 1"), (4, None)])
def test_triggers_6_2_and_4_start_once_and_a_later_mov_does_not_restart(
    trigger: int, fires_on: str | None
) -> None:
    device = _recorder((0, 1, 2, 3, 4, 6))
    device.execute(f"DRT 0 {trigger} 0")
    if fires_on is not None:
        _run(device, 0.005)
        assert not device.servo.recorder.running  # armed, not started
        device.execute(fires_on)
    _run(device, 0.01)
    first = _count(device)
    assert first > 100
    device.execute("MOV 1 1.2")
    _run(device, 0.001)
    assert _count(device) > first


def test_a_model_without_analog_inputs_answers_nothing_there() -> None:
    device = EmulatedController(firmware=Firmware(analog_inputs=False))
    assert device.execute("TSP? 4") is None
    assert device.error == 15
    assert device.execute("TSC?") == ["3"]
    assert "E-727.3CD," in (device.execute("*IDN?") or [""])[0]
    assert device.execute("TSP? 1") is not None


def test_an_analog_target_overrides_mov_and_commands_the_axis() -> None:
    device = EmulatedController(firmware=Firmware(slew_on=False))
    closed_loop(device)
    device.execute("SPA 2 0x06000500 7")  # input 7 (nothing wired: ~0 µm) commands axis 2
    assert _err(device) == 0
    device.execute("MOV 1 3 2 5")
    assert _err(device) == 72  # refused whole
    assert _value(device, "MOV? 1") != 3.0
    device.execute("EMU DRIFT 7 20")  # the input drifts: the axis follows it
    _run(device, 0.2)
    assert _value(device, "MOV? 2") == pytest.approx(4.0, abs=0.05)
    assert _value(device, "POS? 2") == pytest.approx(4.0, abs=0.2)
    by_channel = EmulatedController(firmware=Firmware(parameters={("4", ANALOG_TARGET): 1.0}))
    closed_loop(by_channel)
    by_channel.execute("MOV 1 2")
    assert _err(by_channel) == 72  # the channel's own 0x06000500 names axis 1


def test_the_input_matrix_mixes_a_probe_into_pos() -> None:
    mixed = {("1", INPUT_MATRIX[4]): 0.5}  # half of input 5 (a probe at ~500 µm)
    device = EmulatedController(firmware=Firmware(parameters=mixed))
    gauge = float(device.plant.gauge[0])
    assert _value(device, "POS? 1") == pytest.approx(gauge + 0.5 * 500.0, abs=0.5)
    assert _value(device, "POS? 2") == pytest.approx(float(device.plant.gauge[1]), abs=1e-9)
    device.execute("SPA 1 0x07000504 0")
    assert _err(device) == 60  # the matrix needs a higher command level


def test_a_line_longer_than_the_input_buffer_is_error_3() -> None:
    with running_emulator(firmware=Firmware(input_line_bytes=64)) as emu, raw_socket(emu) as sock:
        sock.sendall(b"SPA? " + b"1 0x07000900 " * 5 + b"\nERR?\n")  # 70 bytes
        assert read_until(sock, b"\n") == b"3\n"
        sock.sendall(b"SPA? " + b"1 0x07000900 " * 4 + b"\nERR?\n")  # 57 bytes: answered
        assert read_until(sock, b"\n").count(b"0x7000900") == 4


def test_a_reconnect_soon_after_a_link_ended_is_refused_when_the_firmware_does() -> None:
    with running_emulator(firmware=Firmware(refuse_reconnect_s=0.5)) as emu:
        with raw_socket(emu) as sock:
            sock.sendall(b"SAI?\n")
            read_until(sock, b"\n")
        wait_until(lambda: emu.session is not None and emu.session.closed.is_set(), 2.0)
        with socket.create_connection(("127.0.0.1", emu.port), timeout=2.0) as again:
            assert again.recv(1) == b""  # closed at once
        wait_until(lambda: _answers(emu.port), 3.0, "a client to be accepted again")


def _answers(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=2.0) as sock:
            sock.settimeout(2.0)
            sock.sendall(b"SAI?\n")
            return sock.recv(16) != b""
    except OSError:  # refused: closed, perhaps with a reset
        return False


def test_one_write_is_answered_from_one_instant_of_the_servo(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A tick's write (``MOV``, then the queries) sees one state of the plant, as on a
    controller whose command task answers it within a servo cycle: a pause between its
    lines (here 30 ms after the first ``POS?``; a thread switch or a collection in the
    emulator's process) must not let the servo run in between."""
    with running_emulator() as emu, raw_socket(emu) as sock:
        closed_loop(emu.device)
        real = emu.device.execute

        def pausing(line: str) -> list[str] | None:
            answer = real(line)
            if line.startswith("POS?"):
                time.sleep(0.03)  # 600 servo cycles: the 10 µm move would be well under way
            return answer

        monkeypatch.setattr(emu.device, "execute", pausing)
        sock.sendall(b"MOV 1 10\nPOS? 1\nPOS? 1\nTSP? 1\n")
        lines = read_until(sock, b"\n", timeout_s=5.0)
        while lines.count(b"\n") < 3:
            lines += read_until(sock, b"\n", timeout_s=5.0)
        values = [float(v.split(b"=")[1]) for v in lines.split(b"\n") if b"=" in v]
        assert len(values) == 3
        assert values[0] < 1.0  # read at the MOV's own instant: not yet moved
        assert values[1] == values[0], values
        assert abs(values[2] - values[0]) < 0.01, values
        monkeypatch.setattr(emu.device, "execute", real)
        wait_until(lambda: _value(emu.device, "POS? 1") > 9.9, 2.0, "the move")  # it runs


def test_a_command_reads_the_plant_at_the_instant_it_arrives() -> None:
    """With the servo thread's chunk made long (0.5 s), a POS? 50 ms after a MOV still
    finds the move under way: the arrival brought the plant to its own instant. Before,
    it read the last chunk's plant, up to a chunk (1 ms, or a late wake) behind."""
    plant = SimulatedStage(PlantParams(servo_rate_hz=Firmware().servo_rate_hz), seed=0)
    device = EmulatedController(servo=Servo(plant, chunk_s=0.5, max_catch_up_s=1.0))
    server = EmulatorServer(device, port=0)
    server.start()
    try:
        with raw_socket(server) as sock:
            closed_loop(device)
            time.sleep(0.6)  # past the thread's first wake: the next one is 0.5 s away
            sock.sendall(b"VCO 1 0\nMOV 1 10\n")
            time.sleep(0.05)  # 1000 servo cycles on the controller's clock
            sock.sendall(b"POS? 1\n")
            value = float(read_until(sock, b"\n", timeout_s=5.0).split(b"=")[1])
        assert value > 5.0, value  # well along its 10 µm, not at its start (0)
    finally:
        server.stop()
