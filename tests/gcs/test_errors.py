"""The controller's error rules, each over a real TCP socket against the emulator, and the
client's typed exceptions for them."""

from __future__ import annotations

import pytest

from server.gcs import controller as q
from server.gcs.errors import (
    AnswerTimeoutError,
    ControllerError,
    InvalidAxisError,
    OutOfLimitsError,
    ServoOffError,
    UnknownCommandError,
    controller_error,
)
from tests.gcs.fixtures import (
    client_of,
    closed_loop,
    raw_socket,
    read_until,
    running_emulator,
)


def test_unknown_command_and_query_answer_nothing_and_set_error_2() -> None:
    with running_emulator() as emu, raw_socket(emu) as sock:
        # Had FOO? or FOO answered anything, it would arrive before ERR?'s answer.
        sock.sendall(b"FOO? 1\nERR?\n")
        assert read_until(sock, b"\n") == b"2\n"
        sock.sendall(b"FOO\nERR?\n")
        assert read_until(sock, b"\n") == b"2\n"


def test_client_times_out_on_an_unknown_query_then_raises_error_2() -> None:
    with running_emulator() as emu, client_of(emu, timeout_s=0.3) as ctl:
        with pytest.raises(UnknownCommandError) as info:
            ctl.link.query(b"XYZ?\n")
        assert (info.value.code, info.value.command) == (2, "XYZ?")
        assert info.value.text == "unknown command"
        assert ctl.identify()  # the link is still in step


def test_errors_are_sticky_until_err_reads_and_clears_them() -> None:
    with running_emulator() as emu, client_of(emu) as ctl:
        closed_loop(emu.device)
        lines = [b"FOO\n", b"TMN? 1\n", b"POS? 1\n", b"ERR?\n", b"ERR?\n"]
        answers = ctl.link.transact(lines, 4)
        assert [a[0] for a in answers[2:]] == ["2", "0"]  # the queries between kept it
        answers = ctl.link.transact([b"FOO\n", b"MOV 1 99\n", b"ERR?\n"], 1)
        assert answers == [["7"]]  # the last error is the one kept


def test_mov_out_of_limits_is_refused_whole() -> None:
    with running_emulator() as emu, client_of(emu) as ctl:
        closed_loop(emu.device)
        ctl.move({"1": 2.0, "2": 3.0, "3": 4.0})
        with pytest.raises(OutOfLimitsError) as info:
            ctl.move({"1": 5.0, "2": 10.5, "3": 6.0})
        assert info.value.code == 7
        assert "MOV 1 5.000000" in info.value.command
        assert ctl.ask(q.targets(["1", "2", "3"])) == {"1": 2.0, "2": 3.0, "3": 4.0}


def test_mov_with_servo_off_is_error_5_and_moves_nothing() -> None:
    with running_emulator() as emu, client_of(emu) as ctl:
        # An E-727 powers up with its servos off: a MOV before SVO is refused.
        assert ctl.ask(q.servo_state(["1", "2", "3"])) == {"1": False, "2": False, "3": False}
        with pytest.raises(ServoOffError):
            ctl.move({"1": 1.0})
        closed_loop(emu.device)
        ctl.move({"1": 1.0, "2": 1.0, "3": 1.0})
        ctl.set_servo({"2": False})
        assert ctl.ask(q.servo_state(["1", "2", "3"])) == {"1": True, "2": False, "3": True}
        with pytest.raises(ServoOffError):
            ctl.move({"1": 3.0, "2": 3.0})
        assert ctl.ask(q.targets(["1"])) == {"1": 1.0}
        ctl.set_servo({"2": True})  # closing the loop holds where the axis is
        held = ctl.ask(q.targets(["2"]))["2"]
        assert held == pytest.approx(ctl.ask(q.positions(["2"]))["2"], abs=0.05)


@pytest.mark.parametrize("stop", [b"STP\n", bytes([24])])
def test_stp_and_24_stop_motion_and_leave_error_10(stop: bytes) -> None:
    with running_emulator() as emu, client_of(emu) as ctl:
        closed_loop(emu.device)
        emu.device.servo.stop()  # a frozen plant: the stop finds the axis where it started
        ctl.link.transact([b"MOV 1 8 2 8 3 8\n", stop, b"ERR?\n"], 1)
        held = ctl.ask(q.targets(["1", "2", "3"]))
        pos = ctl.ask(q.positions(["1", "2", "3"]))
        assert all(held[a] == pytest.approx(max(pos[a], 0.0), abs=1e-5) for a in held)
        assert all(v < 1.0 for v in held.values())  # not 8: the target was dropped
    with running_emulator() as emu, client_of(emu) as ctl:
        ctl.link.write([stop])
        assert ctl.error() == 10


def test_stop_method_reads_its_own_error_10() -> None:
    with running_emulator() as emu, client_of(emu) as ctl:
        ctl.stop()
        assert ctl.error() == 0


def test_ready_and_moving() -> None:
    with running_emulator() as emu, client_of(emu) as ctl:
        closed_loop(emu.device)
        assert ctl.ready()
        emu.device.servo.stop()
        ctl.move({"2": 4.0})
        assert ctl.moving() == 0b010


def test_invalid_axis_in_a_query_answers_nothing_and_sets_15() -> None:
    with running_emulator() as emu, client_of(emu, timeout_s=0.3) as ctl:
        with pytest.raises(InvalidAxisError):
            ctl.ask(q.positions(["9"]))
        with pytest.raises(InvalidAxisError):
            ctl.move({"4": 1.0})


@pytest.mark.parametrize(
    ("line", "code"),
    [
        (b"MOV\n", 26),
        (b"MOV 1\n", 24),
        (b"MOV 1 abc\n", 1),
        (b"SVO 1 2\n", 17),
        (b"SPA 1 0x07000300 1\n", 60),
        (b"SPA 1 0x12345678 1\n", 54),
        (b"DRC 9 1 2\n", 57),
        (b"DRC 1 1 5\n", 58),  # record option 5: not the E-727's
        (b"DRC 1 7 2\n", 59),  # source channel 7: no such axis
        (b"DRT 1 9 0\n", 17),
        (b"DRT 1 6 0\n", 17),  # the E-727's HDR? lists no trigger 6
        (b"HLT 9\n", 15),
        (b"M" * 300 + b"\n", 3),  # longer than the input buffer
    ],
)
def test_bad_set_commands_store_their_code(line: bytes, code: int) -> None:
    with running_emulator() as emu, raw_socket(emu) as sock:
        sock.sendall(line + b"ERR?\n")
        assert read_until(sock, b"\n") == f"{code}\n".encode()


def test_recorder_codes_58_is_the_option_and_59_the_source_channel() -> None:
    assert "option" in controller_error(58).text
    assert "source channel" in controller_error(59).text
    assert "analog input" in controller_error(72).text


def test_hlt_stops_the_axes_it_names_and_leaves_error_10() -> None:
    with running_emulator() as emu, client_of(emu) as ctl:
        closed_loop(emu.device)
        emu.device.servo.stop()  # a frozen plant: the axes stay where they start
        ctl.move({"1": 8.0, "2": 8.0, "3": 8.0})
        ctl.halt(["2"])  # reads and clears the error 10 HLT leaves
        held = ctl.ask(q.targets(["1", "2", "3"]))
        assert held["1"] == held["3"] == 8.0
        assert held["2"] < 1.0
        assert ctl.error() == 0


def test_unlisted_codes_still_carry_code_and_text() -> None:
    err = controller_error(302, "SVA 1 200")
    assert type(err) is ControllerError
    assert err.code == 302
    assert "voltage" in err.text
    assert "SVA 1 200" in str(err)


def test_data_recorder_serves_drr_with_its_header() -> None:
    with running_emulator() as emu, client_of(emu) as ctl:
        closed_loop(emu.device)
        ctl.configure_recorder(1, "1", 1)  # commanded position of axis 1
        ctl.configure_recorder(2, "1", 2)  # actual position of axis 1
        ctl.set_record_rate(10)
        assert ctl.record_rate() == 10
        ctl.recorder_trigger(0, 1)  # start on a position-changing command
        ctl.move({"1": 3.0})
        rec = emu.device.servo.recorder
        deadline_ok = _wait(lambda: rec.count >= 100)
        assert deadline_ok
        data = ctl.read_recorded(1, 100, [1, 2])
        assert data.values.shape == (100, 2)
        assert data.sample_time_s == pytest.approx(10 * 5e-5)  # RTR x the 20 kHz cycle
        assert data.header["SEPARATOR"] == "32"
        assert data.header["VERSION"] == "1"
        assert data.names == ("Commanded Position of axis 1", "Actual Position of axis 1")
        assert (data.values[:, 0] == 3.0).all()
        assert data.values[-1, 1] == pytest.approx(3.0, abs=0.05)  # the step settled


def test_drr_before_anything_was_recorded_is_77() -> None:
    with running_emulator() as emu, client_of(emu, timeout_s=0.3) as ctl:
        with pytest.raises(ControllerError) as info:
            ctl.read_recorded(1, 10, [1])
        assert info.value.code == 77


def test_a_dropped_answer_with_no_error_is_a_timeout() -> None:
    with running_emulator() as emu, client_of(emu, timeout_s=0.3) as ctl:
        ctl.link.write([b"EMU DROP 1\n"])
        with pytest.raises(AnswerTimeoutError):
            ctl.identify()
        assert ctl.axes() == ("1", "2", "3")


def _wait(condition: object, timeout_s: float = 5.0) -> bool:
    from tests.gcs.fixtures import wait_until

    wait_until(condition, timeout_s)  # type: ignore[arg-type]
    return True
