"""The GCS backend driven through the Stage protocol against the emulator over TCP: what
it learns at connect, one round trip per tick, ERR? only when needed, the out-of-band
latched stop, and its reaction to every injected fault and to restarts."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import pytest

from server.common.errors import DeviceError, FaultError, NotConnectedError
from server.common.settings import Settings
from server.emulator import EmulatedController, EmulatorServer
from server.stage_process.backends.gcs import RATES_HZ, GCSStage, sustainable_rate_hz
from server.stage_process.backends.registry import make_stage
from server.stage_process.backends.registry import names as available
from sim.plant import PlantParams, SimulatedStage
from sim.types import Actuators
from sim.workspace import StrokeRange
from tests.gcs.fixtures import running_emulator, wait_until


def _stage(emu: EmulatorServer, timeout_s: float = 1.0, **kw: object) -> GCSStage:
    return GCSStage("127.0.0.1", emu.port, timeout_s=timeout_s, **kw)  # type: ignore[arg-type]


def test_create_reads_the_settings_and_does_no_io(tmp_path: Path) -> None:
    settings = Settings(
        stage="gcs", data_dir=tmp_path,
        stage_options={"address": "127.0.0.1:1", "probe_channels": (4, 5, 7), "timeout_s": 0.5},
    )  # fmt: skip
    stage = make_stage(settings)
    assert isinstance(stage, GCSStage)
    assert (stage.link.port, stage.probe_channels, stage.link.timeout_s) == (
        1,
        ("4", "5", "7"),
        0.5,
    )
    assert not stage.link.connected
    with pytest.raises(NotConnectedError):
        stage.exchange(None, 0.001)
    with pytest.raises(NotConnectedError, match=r"127\.0\.0\.1:1"):
        stage.connect()  # nothing listens on port 1
    with pytest.raises(ValueError, match="gcs-address"):
        make_stage(Settings(stage="gcs", data_dir=tmp_path))
    assert "gcs" in available()


def test_connect_learns_stroke_servo_rate_identity_and_its_round_trip() -> None:
    plant = SimulatedStage(PlantParams(stroke=StrokeRange(0.0, 12.0), servo_rate_hz=20_000.0))
    with running_emulator(plant=plant) as emu:
        stage = _stage(emu)
        readings = stage.connect()
        info = stage.info
        assert info.kind == "gcs"
        assert info.stroke == StrokeRange(0.0, 12.0)  # from TMN?/TMX?, not a default
        assert info.servo_rate_hz == pytest.approx(20_000.0)  # from SPA? 0x0E000200
        assert "E-727" in info.identity
        assert info.max_rate_hz in RATES_HZ
        assert math.isfinite(stage.round_trip_s[1])
        assert readings.probe_um is not None
        assert readings.true_pose is None
        assert emu.device.counts["MOV"] == 0  # connecting never moves the controller
        assert emu.device.counts["ATZ"] == 0  # nor runs AutoZero
        assert info.learned["servo_switched_on"] == ["1", "2", "3"]  # off at power-up
        assert info.learned["connect_s"] == stage.connect_s < 1.0
        assert info.refusal == ""
        stage.close()


@pytest.mark.parametrize(
    ("p90_s", "rate_hz"), [(1e-4, 2000.0), (0.4e-3, 1000.0), (1.8e-3, 250.0), (1.0, 1 / 1.5)]
)
def test_the_rate_is_the_round_trip_with_margin_rounded_down(p90_s: float, rate_hz: float) -> None:
    assert sustainable_rate_hz(p90_s, 10_000.0) == rate_hz
    assert sustainable_rate_hz(p90_s, 500.0) == min(rate_hz, 500.0)


def test_a_tick_is_one_round_trip_and_err_is_asked_only_after_a_move() -> None:
    with running_emulator() as emu:
        stage = _stage(emu)
        stage.connect()
        counts = emu.device.counts
        trips, errs = stage.link.round_trips, counts["ERR?"]
        stage.exchange(None, 0.001)
        stage.exchange(Actuators(1.0, 2.0, 3.0), 0.001)
        stage.exchange(Actuators(1.0, 2.0, 3.0), 0.001)  # unchanged: no MOV, no ERR?
        assert stage.link.round_trips - trips == 3
        assert (counts["MOV"], counts["ERR?"] - errs) == (1, 1)
        assert counts["POS?"] == counts["ONT?"] == counts["VOL?"]
        stage.close()


def test_moves_reach_their_targets_and_held_targets_is_mov_query() -> None:
    with running_emulator() as emu:
        stage = _stage(emu)
        stage.connect()
        target = Actuators(4.0, 6.0, 2.5)
        stage.exchange(target, 0.001)

        def settled() -> bool:
            r = stage.exchange(target, 0.001)
            return all(r.on_target) and all(
                abs(a - b) < 0.05 for a, b in zip(r.strain_um, target, strict=True)
            )

        wait_until(settled, 5.0, "the axes on target")
        assert stage.held_targets() == target
        stage.close()


def test_emergency_stop_goes_out_while_another_thread_waits_for_an_answer() -> None:
    with running_emulator() as emu:
        stage = _stage(emu, timeout_s=5.0)
        stage.connect()
        stage.exchange(Actuators(8.0, 8.0, 8.0), 0.001)
        stage.link.write([b"EMU LATENCY 1.0\n"])
        blocked = threading.Thread(target=stage.exchange, args=(None, 0.001))
        polls = emu.device.counts["POS?"]
        blocked.start()
        wait_until(lambda: emu.device.counts["POS?"] > polls, 2.0, "the tick's queries to arrive")
        stage.emergency_stop()
        wait_until(lambda: emu.device.error == 10, 0.5, "the controller to see #24")
        assert blocked.is_alive()  # the reader still waits for its late answer
        blocked.join(10)
        stage.link.write([b"EMU LATENCY 0\n"])
        stage.close()


def test_the_stop_latches_until_rearm_and_its_error_10_counts_as_success() -> None:
    with running_emulator() as emu:
        stage = _stage(emu)
        stage.connect()
        stage.exchange(Actuators(2.0, 2.0, 2.0), 0.001)
        stage.emergency_stop()
        held = stage.held_targets()
        moves = emu.device.counts["MOV"]
        r = stage.exchange(Actuators(9.0, 9.0, 9.0), 0.001)
        assert r.device_error is None  # error 10 after our own #24 is the stop confirmed
        assert emu.device.error == 0  # read with ERR?, which cleared it
        assert stage.exchange(Actuators(9.0, 9.0, 9.0), 0.001).device_error is None
        assert emu.device.counts["MOV"] == moves  # latched: no target went out
        assert stage.held_targets() == held
        stage.rearm()
        stage.exchange(Actuators(9.0, 9.0, 9.0), 0.001)
        assert stage.held_targets() == Actuators(9.0, 9.0, 9.0)
        stage.close()


def test_the_stop_latch_survives_a_reconnect() -> None:
    with running_emulator() as emu:
        stage = _stage(emu)
        stage.connect()
        stage.emergency_stop()
        stage.close()
        wait_until(lambda: emu.session is not None and emu.session.closed.is_set(), 2.0)
        stage.connect()
        moves = emu.device.counts["MOV"]
        stage.exchange(Actuators(5.0, 5.0, 5.0), 0.001)
        assert emu.device.counts["MOV"] == moves  # only rearm() releases it
        stage.rearm()
        stage.exchange(Actuators(5.0, 5.0, 5.0), 0.001)
        assert emu.device.counts["MOV"] == moves + 1
        stage.close()


def test_a_refused_move_raises_device_error_with_code_and_command() -> None:
    with running_emulator() as emu:
        stage = _stage(emu)
        stage.connect()
        stage.link.write([b"EMU ERROR 5\n"])
        with pytest.raises(DeviceError) as info:
            stage.exchange(Actuators(3.0, 3.0, 3.0), 0.001)
        assert info.value.code == 5
        assert info.value.command.startswith("MOV 1 3.000000")
        assert max(stage.held_targets()) < 0.1  # where the servo closed at connect
        stage.close()


def test_a_dropped_answer_is_a_lost_link_within_the_timeout_and_reconnect_works() -> None:
    with running_emulator() as emu:
        stage = _stage(emu, timeout_s=0.3)
        stage.connect()
        stage.exchange(Actuators(3.0, 4.0, 5.0), 0.001)
        stage.link.write([b"EMU DROP 1\n"])
        t0 = time.monotonic()
        with pytest.raises(NotConnectedError):
            stage.exchange(None, 0.001)
        assert time.monotonic() - t0 < 0.3 + 0.5
        with pytest.raises(NotConnectedError):
            stage.exchange(None, 0.001)  # closed, not half-open
        wait_until(lambda: emu.session is not None and emu.session.closed.is_set(), 2.0)
        stage.connect()
        assert stage.held_targets() == Actuators(3.0, 4.0, 5.0)
        stage.close()


def test_a_dropped_link_is_noticed_at_once() -> None:
    with running_emulator() as emu:
        stage = _stage(emu, timeout_s=5.0)
        stage.connect()
        stage.link.write([b"EMU DISCONNECT 1\n"])
        t0 = time.monotonic()
        with pytest.raises(NotConnectedError, match="closed"):
            stage.exchange(None, 0.001)
        assert time.monotonic() - t0 < 1.0  # not the 5 s timeout
        emu.drop_client()


def test_nan_and_frozen_probes_are_faults_naming_the_input() -> None:
    with running_emulator() as emu:
        stage = _stage(emu, frozen_ticks=20)
        stage.connect()
        stage.link.write([b"EMU NAN 6\n"])
        with pytest.raises(FaultError, match="input 6 reads nan"):
            stage.exchange(None, 0.001)
        stage.link.write([b"EMU CLEAR\n", b"EMU FREEZE 5\n"])

        def tick_until_fault() -> None:
            for _ in range(25):
                stage.exchange(None, 0.001)

        with pytest.raises(FaultError, match="input 5 frozen"):
            tick_until_fault()
        stage.close()


def test_servo_off_at_connect_is_switched_on_without_a_move() -> None:
    with running_emulator() as emu:
        emu.device.execute("SVO 1 1 2 1 3 1")
        emu.device.execute("MOV 1 4 2 4 3 4")
        wait_until(lambda: all(emu.device.servo.on_target), 5.0)
        emu.device.execute("SVO 2 0")
        stage = _stage(emu)
        r = stage.connect()
        assert r.servo_on == (True, True, True)
        assert stage.held_targets()[1] == pytest.approx(r.strain_um[1], abs=0.05)
        assert emu.device.counts["MOV"] == 1  # only ours
        stage.close()


def test_a_console_restart_picks_up_what_the_controller_holds() -> None:
    with running_emulator() as emu:
        first = _stage(emu)
        first.connect()
        first.exchange(Actuators(3.0, 5.0, 7.0), 0.001)
        first.close()  # the console process goes away; the controller keeps its targets
        wait_until(lambda: emu.session is not None and emu.session.closed.is_set(), 2.0)
        moves = emu.device.counts["MOV"]
        second = _stage(emu)
        second.connect()
        assert second.held_targets() == Actuators(3.0, 5.0, 7.0)
        assert emu.device.counts["MOV"] == moves
        second.close()


def test_reconnect_after_the_emulator_restarts() -> None:
    emu = EmulatorServer(EmulatedController(seed=1), port=0)
    emu.start()
    port = emu.port
    stage = GCSStage("127.0.0.1", port, timeout_s=1.0)
    stage.connect()
    stage.exchange(Actuators(2.0, 2.0, 2.0), 0.001)
    emu.stop()  # power off
    with pytest.raises(NotConnectedError):
        stage.exchange(None, 0.001)
    with pytest.raises(NotConnectedError):
        stage.connect()  # nothing listens
    emu2 = EmulatorServer(EmulatedController(seed=2), port=port)
    emu2.start()
    try:
        t0 = time.monotonic()
        stage.connect()
        reconnect_s = time.monotonic() - t0
        assert reconnect_s < 2.0
        assert max(stage.held_targets()) < 0.1  # a fresh controller's, servo closed at rest
        assert emu2.device.counts["MOV"] == 0
    finally:
        stage.close()
        emu2.stop()
