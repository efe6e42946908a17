"""The wave generator: the emulator's commands as an E-727's (GCS.md, last section), the
client's tables and run over TCP, and what each refuses with which code."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from server.emulator import EmulatedController, Firmware
from server.emulator.wavegen import WAVE_STEP_CYCLES
from server.gcs import Connection, GCSError, ProtocolError
from server.gcs.learn import SENTINEL
from server.gcs.recorder import parse_drr
from server.gcs.recording import Table
from server.gcs.wave import LINE_BYTES, WaveRun, learn_wave, wave_lines
from tests.gcs.fixtures import closed_loop, replayed_controller, running_emulator, wait_until

RATE_HZ = Firmware().servo_rate_hz
WTR = 20  # servo cycles per table point: 1 kHz at 20 kHz


def _run(device: EmulatedController, cycles: int) -> None:
    """Advance the servo by ``cycles`` in 1 ms wakes, as its thread does."""
    with device.servo.lock:
        while cycles > 0:
            n = min(cycles, round(1e-3 * RATE_HZ))
            device.servo._advance(n)
            cycles -= n


def _err(device: EmulatedController) -> int:
    return int((device.execute("ERR?") or ["?"])[0])


def _target(device: EmulatedController, axis: int = 1) -> float:
    answer = device.execute(f"MOV? {axis}")
    assert answer is not None
    return float(answer[0].split("=")[1])


def _load(device: EmulatedController, values: np.ndarray, table: int = 1) -> None:
    for line in wave_lines(table, values):
        assert device.execute(line.decode().strip()) is None
        assert _err(device) == 0


def _ready(values: np.ndarray) -> EmulatedController:
    """A controller servoing at the table's first point, table 1 on generator 1."""
    device = EmulatedController()
    closed_loop(device)
    device.execute(f"MOV 1 {values[0]:.6f}")
    _run(device, 2000)
    _load(device, values)
    for cmd in ("WSL 1 1", f"WTR 0 {WTR} 1", "WGC 1 1", "WOS 1 0"):
        device.execute(cmd)
        assert _err(device) == 0
    return device


RAMP = np.linspace(4.0, 6.0, 101)  # 2 µm in 100 points: 0.1 s at 1 kHz


def test_the_table_goes_up_in_lines_the_controller_takes_and_comes_back() -> None:
    values = np.random.default_rng(1).uniform(0, 10, 1000)
    lines = wave_lines(3, values)
    assert all(len(line) <= LINE_BYTES for line in lines)
    assert lines[0].startswith(b"WAV 3 X PNT 1 ")
    assert all(line.startswith(b"WAV 3 & PNT 1 ") for line in lines[1:])
    device = EmulatedController()
    _load(device, values, table=3)
    back = parse_drr(device.execute("GWD? 1 1000 3") or [], 1).values[:, 0]
    assert_allclose(back, values, atol=5e-6)  # the upload's 10 pm resolution
    assert device.execute("WMS? 3") == [f"3={Firmware().wave_table_points}"]


def test_a_running_generator_drives_its_axis_and_motion_gets_error_73() -> None:
    device = _ready(RAMP)
    device.execute("WGO 1 1")
    assert _err(device) == 0
    assert device.execute_byte(9) == b"1"
    for refused in ("MOV 1 5", "SVO 1 0", "WAV 1 X PNT 1 2 1 2", "WTR 1 10 1"):
        device.execute(refused)
        assert _err(device) == 73, refused
    assert device.execute("MOV 2 5") is None  # axis 2 has no generator running
    assert _err(device) == 0
    _run(device, 50 * WTR)  # half the table: point 50, linearly between points
    assert _target(device) == pytest.approx(
        RAMP[50], abs=(RAMP[1] - RAMP[0]) * WAVE_STEP_CYCLES / WTR
    )
    _run(device, 60 * WTR)
    assert device.execute_byte(9) == b"0"  # one cycle of the table, then it stops
    assert _target(device) == pytest.approx(RAMP[-1])  # holding the last point
    assert device.execute("POS? 1") is not None
    device.execute("MOV 1 5")
    assert _err(device) == 0


@pytest.mark.parametrize("stop", ["#24", "STP", "HLT 1"])
def test_a_stop_ends_the_generator_where_the_axis_is(stop: str) -> None:
    device = _ready(RAMP)
    device.execute("WGO 1 1")
    _run(device, 30 * WTR)
    if stop == "#24":
        device.execute_byte(24)
    else:
        device.execute(stop)
    assert device.execute_byte(9) == b"0"
    assert _err(device) == 10
    held = _target(device)
    _run(device, 30 * WTR)
    assert _target(device) == held
    assert RAMP[20] < held < RAMP[40]


def test_wgo_starts_the_default_triggered_record_on_its_first_cycle() -> None:
    device = _ready(RAMP)
    for cmd in ("DRC 1 1 1", "DRC 2 1 2", "RTR 5", "DRT 0 0 0", "WGO 1 1"):
        device.execute(cmd)
        assert _err(device) == 0
    _run(device, 110 * WTR)
    rows = parse_drr(device.execute("DRR? 1 401 1 2") or [], 2)
    commanded = rows.values[:, 0]
    # Row i at i * RTR cycles, table point k at k * WTR: row 4k is point k (the servo
    # follows the output in steps of WAVE_STEP_CYCLES, valued at their middle).
    step = (RAMP[1] - RAMP[0]) * WAVE_STEP_CYCLES / WTR
    assert_allclose(commanded[::4][:100], RAMP[:100], atol=step)
    assert rows.sample_time_s == pytest.approx(5 / RATE_HZ)


@pytest.mark.parametrize(
    ("command", "code"),
    [
        ("WAV 1 X PNT 2 2 1 2", 17),  # a segment starts at point 1
        ("WAV 1 X PNT 1 3 1 2", 24),  # the count does not match
        ("WAV 1 X SIN_P 1 100 1 0", 1),  # only PNT segments here
        ("WAV 9 X PNT 1 2 1 2", 17),  # no table 9
        ("WSL 4 1", 17),  # three generators
        ("WGO 1 2", 17),  # start modes 0, 1 and 257 only
        ("WGO 2 1", 17),  # generator 2 has no table
        ("WTR 0 0 1", 17),  # a rate of at least one servo cycle
    ],
)
def test_what_the_wave_commands_refuse(command: str, code: int) -> None:
    device = _ready(RAMP)
    device.execute(command)
    assert _err(device) == code


def test_a_table_beyond_wms_is_refused() -> None:
    device = EmulatedController(firmware=Firmware(wave_table_points=10))
    device.execute("WAV 1 X PNT 1 8 " + " ".join(["1"] * 8))
    assert _err(device) == 0
    device.execute("WAV 1 & PNT 1 3 1 1 1")
    assert _err(device) == 17
    assert device.execute("WMS? 1") == ["1=10"]


def test_the_client_runs_a_path_on_the_generators_over_tcp() -> None:
    values = np.column_stack([RAMP, RAMP[::-1], np.full(len(RAMP), 5.0)])
    with running_emulator() as emu:
        closed_loop(emu.device)
        emu.device.execute("MOV 1 4 2 6 3 5")
        link = Connection("127.0.0.1", emu.port, 2.0)
        link.connect()
        try:
            facts = learn_wave(link, SENTINEL, link.query(SENTINEL))
            assert (facts.generators, facts.table_points) == (3, Firmware().wave_table_points)
            run = WaveRun(link, ("1", "2", "3"), RATE_HZ, WTR, lambda: False, lambda: 0.0)
            run.upload(values)
            assert run.check(values) <= 5e-6
            tables = tuple(Table(k, str(k), 2, f"gauge_{k}_um") for k in (1, 2, 3))
            run.start(tables, 4)
            assert run.running()
            wait_until(lambda: not run.running(), 5.0, "the generators to stop")
            n = run.wait_recorded(len(RAMP) * WTR // 4, 1, 2.0)
            gauges, sample_s, names = run.read_record(n, tables, None)
        finally:
            link.close()
    assert sample_s == pytest.approx(4 / RATE_HZ)
    assert len(names) == 3
    assert gauges.shape == (n, 3)
    assert gauges[-1] == pytest.approx(values[-1], abs=0.05)  # the servo arrived there
    middle = len(RAMP) // 2
    assert gauges[middle * WTR // 4] == pytest.approx(values[middle], abs=0.05)


def test_check_finds_a_table_that_came_back_different() -> None:
    with running_emulator() as emu:
        link = Connection("127.0.0.1", emu.port, 2.0)
        link.connect()
        try:
            run = WaveRun(link, ("1", "2", "3"), RATE_HZ, WTR, lambda: False, lambda: 0.0)
            values = np.column_stack([RAMP] * 3)
            run.upload(values)
            with emu.device.servo.lock:
                emu.device.servo.waves.tables[1][7] += 0.001  # one point of table 2
            with pytest.raises(ProtocolError, match=r"off by up to 0\.001"):
                run.check(values)
        finally:
            link.close()


def test_a_latched_stop_starts_nothing() -> None:
    with running_emulator() as emu:
        closed_loop(emu.device)
        link = Connection("127.0.0.1", emu.port, 2.0)
        link.connect()
        try:
            run = WaveRun(link, ("1", "2", "3"), RATE_HZ, WTR, lambda: True, lambda: 0.0)
            run.upload(np.column_stack([RAMP] * 3))
            with pytest.raises(GCSError, match="latched"):
                run.start((), 1)
            assert not run.running()
        finally:
            link.close()


def test_a_firmware_without_a_wave_generator_says_so_without_a_timeout() -> None:
    answers = {"*IDN?": "PI E-727 without a wave generator"}
    with replayed_controller(answers) as port:
        link = Connection("127.0.0.1", port, 2.0)
        link.connect()
        try:
            facts = learn_wave(link, SENTINEL, ["PI E-727 without a wave generator"])
        finally:
            link.close()
    assert facts.generators == 0
    assert "TWG? unanswered (error 2)" in facts.why
