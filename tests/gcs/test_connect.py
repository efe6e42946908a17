"""What the GCS backend learns at connect, what it degrades, what it refuses and how it
watches the controller: against the emulator over TCP, each firmware switch as a real
controller might differ."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from server.common.errors import DeviceError, FaultError
from server.emulator import EmulatorServer, Firmware
from server.gcs.params import ANALOG_TARGET, INPUT_MATRIX
from server.stage_process.backends import RecordingStage, ServoStage
from server.stage_process.backends.gcs import GCSStage, Options
from sim.types import Actuators
from tests.gcs.fixtures import running_emulator, wait_until


@contextmanager
def connected(
    firmware: Firmware | None = None, timeout_s: float = 2.0, **stage_kw: object
) -> Iterator[tuple[EmulatorServer, GCSStage]]:
    with running_emulator(firmware=firmware) as emu:
        stage = GCSStage("127.0.0.1", emu.port, timeout_s=timeout_s, **stage_kw)  # type: ignore[arg-type]
        stage.connect()
        try:
            yield emu, stage
        finally:
            stage.close()


def test_missing_optional_commands_degrade_features_without_a_timeout() -> None:
    bare = Firmware(has_help=False, has_hdr=False, has_overflow=False)
    with connected(bare, timeout_s=2.0) as (_, stage):
        assert stage.connect_s < 1.0  # three unknown queries, not three 2 s timeouts
        degraded = {d["feature"]: d["reason"] for d in stage.info.learned["degraded"]}  # type: ignore[union-attr]
        assert set(degraded) == {
            "command list",
            "record trigger and options from HDR?",
            "overflow watch (OVF?)",
        }
        assert "error 2" in degraded["overflow watch (OVF?)"]
        assert stage.info.learned["commands"] is None
        record = stage.info.learned["record"]
        assert record["trigger"] == 4  # type: ignore[index]
        assert "assumed" in record["why"]  # type: ignore[index]
        stage.exchange(None, 0.004)
        assert stage.info.refusal == ""


def test_the_record_trigger_and_rate_come_from_hdr_and_the_servo_cycle() -> None:
    with connected(Firmware(triggers=(0, 1, 2, 3, 4, 6))) as (_, stage):
        assert stage.info.learned["record"]["trigger"] == 6  # type: ignore[index]
    with connected(Firmware(servo_rate_hz=10_000.0)) as (_, stage):
        record = stage.info.learned["record"]
        assert (record["trigger"], record["rtr_cycles"]) == (4, 1)  # type: ignore[index]
        assert stage.info.controller_record_hz == 10_000.0
    with connected(Firmware(triggers=(0, 1))) as (_, stage):  # only the one that restarts
        assert stage.info.controller_record_hz == 0.0
        with pytest.raises(FaultError, match="none starts once"):
            stage.arm_record()


def test_servo_left_off_when_told_and_its_state_is_reported() -> None:
    with connected(servo_on_connect=False) as (emu, stage):
        assert isinstance(stage, ServoStage)
        assert isinstance(stage, RecordingStage)
        assert stage.servo_state() == (False, False, False)
        assert stage.info.learned["servo_on"] == {"1": False, "2": False, "3": False}
        assert stage.info.learned["servo_switched_on"] == []
        assert emu.device.counts["SVO"] == 0
        with pytest.raises(DeviceError) as info:
            stage.exchange(Actuators(1.0, 1.0, 1.0), 0.004)
        assert info.value.code == 5
        stage.set_servo({0: True, 1: True, 2: True})  # the operator's action
        assert stage.servo_state() == (True, True, True)
        stage.exchange(Actuators(1.0, 1.0, 1.0), 0.004)


def test_the_option_comes_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MICROSTAGE_GCS_SERVO_ON_CONNECT", "false")
    assert Options(address="127.0.0.1:50000").servo_on_connect is False


def _refused(stage: GCSStage, emu: EmulatorServer, words: str) -> None:
    assert words in stage.info.refusal
    counts = dict(emu.device.counts)
    with pytest.raises(FaultError, match="refuses to drive") as info:
        stage.exchange(Actuators(2.0, 2.0, 2.0), 0.004)
    assert words in str(info.value)
    stage.emergency_stop()  # nothing goes to a controller the console will not drive
    assert dict(emu.device.counts) == counts


def test_an_analog_input_commanding_an_axis_is_refused_naming_the_parameter() -> None:
    with connected(Firmware(parameters={("2", ANALOG_TARGET): 4.0})) as (emu, stage):
        _refused(stage, emu, "parameter 0x06000500 of axis 2 is 4")
        assert "POST /api/reset" in stage.info.refusal
        assert emu.device.counts["SVO"] == 0  # nor switched on
        emu.device.execute("SPA 2 0x06000500 0")  # the operator clears it
        stage.rearm()  # the loop's reset
        assert stage.info.refusal == ""
        stage.exchange(Actuators(2.0, 2.0, 2.0), 0.004)


def test_a_probe_mixed_into_pos_is_refused_naming_the_coefficient() -> None:
    mixed = Firmware(parameters={("3", INPUT_MATRIX[5]): 0.25})
    with connected(mixed) as (emu, stage):
        _refused(stage, emu, "parameter 0x07000505 of axis 3 is 0.25: input 6 is mixed into POS?")


def test_no_analog_inputs_is_a_clear_error_at_once_naming_the_channels() -> None:
    with connected(Firmware(analog_inputs=False), timeout_s=2.0) as (emu, stage):
        assert stage.connect_s < 1.0  # no TSP? timeout
        _refused(stage, emu, "no analog input on channel(s) 4, 5, 6")
        assert stage.info.learned["missing_probe_channels"] == ["4", "5", "6"]


def test_a_servo_that_drops_by_itself_is_a_fault_and_the_operators_switch_is_not() -> None:
    with connected() as (emu, stage):
        every = stage.watch.every
        assert every >= 1
        polls, trips = emu.device.counts["SVO?"], stage.link.round_trips
        for _ in range(3 * every):
            stage.exchange(None, 0.004)
        assert emu.device.counts["SVO?"] - polls == 3  # every N-th tick carries SVO?
        assert stage.link.round_trips - trips == 3 * every  # and costs no round trip
        stage.set_servo({0: False})
        for _ in range(2 * every):
            assert stage.exchange(None, 0.004).servo_on == (False, True, True)
        emu.device.execute("EMU SERVO_DROP 2")
        with pytest.raises(FaultError, match="servo of axis 2 switched off without"):
            _tick(stage, 2 * every)
        stage.rearm()  # what was found becomes what is expected: no second fault
        for _ in range(2 * every):
            stage.exchange(None, 0.004)


def test_an_overflow_is_a_fault() -> None:
    with connected() as (emu, stage):
        stage.exchange(Actuators(5.0, 5.0, 5.0), 0.004)
        wait_until(lambda: all(stage.exchange(None, 0.004).on_target), 5.0, "on target")
        emu.device.execute("EMU STROKE 1 0.05")  # the amplifier of axis 1 saturates
        t0 = time.monotonic()
        with pytest.raises(FaultError, match=r"overflow on axis 1 \(OVF\?\)"):
            _tick(stage, 4 * stage.watch.every)
        assert time.monotonic() - t0 < 1.0


def _tick(stage: GCSStage, n: int) -> None:
    for _ in range(n):
        stage.exchange(None, 0.004)


def test_slew_rate_autozero_and_vco_are_read_at_connect() -> None:
    with connected(Firmware(slew_um_per_ms=2.5, autozero_done=True)) as (_, stage):
        learned = stage.info.learned
        assert learned["slew_rate_um_per_ms"] == {"1": 2.5, "2": 2.5, "3": 2.5}
        assert learned["slew_limited"] == {"1": True, "2": True, "3": True}
        assert learned["autozero_done"] == {"1": True, "2": True, "3": True}
        assert learned["identity"] == stage.info.identity
        assert learned["syntax_version"] == "2.0"
        assert learned["input_channels"] == 7


def test_a_device_echo_and_an_asked_echo_both_connect() -> None:
    for echo in ("device", "asked"):
        with connected(Firmware(spa_echo=echo)) as (_, stage):
            assert stage.info.servo_rate_hz == 20_000.0
