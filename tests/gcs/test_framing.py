"""GCS 2.0 framing, in the client's parser and on the emulator's real TCP socket."""

from __future__ import annotations

import math
import socket

import pytest

from server.emulator import Firmware
from server.gcs.errors import ProtocolError
from server.gcs.framing import AnswerBuffer, encode_command, format_number, parse_hex_mask
from tests.gcs.fixtures import (
    client_of,
    closed_loop,
    raw_socket,
    read_until,
    running_emulator,
)


def test_an_answer_continues_while_a_line_ends_in_space_lf() -> None:
    buf = AnswerBuffer()
    buf.feed(b"1=1.0 \n2=2.0 \n")
    assert buf.next_answer() is None  # two continuation lines: not finished
    buf.feed(b"3=3.0\nERR")
    assert buf.next_answer() == ["1=1.0", "2=2.0", "3=3.0"]
    assert buf.next_answer() is None
    buf.feed(b"?\n")
    assert buf.next_answer() == ["ERR?"]


def test_answers_are_cp1252() -> None:
    buf = AnswerBuffer()
    buf.feed("µm ±0.5 °\n".encode("cp1252"))
    assert buf.next_answer() == ["µm ±0.5 °"]


def test_a_runaway_line_is_a_protocol_error() -> None:
    buf = AnswerBuffer()
    buf.feed(b"x" * 70_000)
    with pytest.raises(ProtocolError):
        buf.next_answer()


def test_commands_are_one_lf_terminated_line() -> None:
    assert encode_command("MOV", ["1", 10.5, "2", 20.0]) == b"MOV 1 10.500000 2 20.000000\n"
    with pytest.raises(ValueError, match="finite"):
        format_number(math.nan)
    with pytest.raises(ValueError, match="one line"):
        encode_command("MOV", ["1\n2"])


@pytest.mark.parametrize(("text", "mask"), [("0", 0), ("5", 5), ("0x7", 7), ("A", 10)])
def test_moving_mask_with_or_without_prefix(text: str, mask: int) -> None:
    assert parse_hex_mask(text, "#5") == mask


def test_per_axis_answers_on_the_wire_with_ten_digits() -> None:
    with running_emulator() as emu, raw_socket(emu) as sock:
        sock.sendall(b"TMX? 1 2 3\n")
        raw = read_until(sock, b"\n")
        assert raw == b"1=1.000000000e+01 \n2=1.000000000e+01 \n3=1.000000000e+01\n"
        sock.sendall(b"SAI?\n")
        assert read_until(sock, b"\n") == b"1 \n2 \n3\n"
        sock.sendall(b"tmn? 2\n")  # mnemonics are case-insensitive
        assert read_until(sock, b"\n") == b"2=0.000000000e+00\n"
    with running_emulator(firmware=Firmware(digits=7)) as emu, raw_socket(emu) as sock:
        sock.sendall(b"TMX? 1\n")  # the first emulator's form, a switch away
        assert read_until(sock, b"\n") == b"1=1.000000e+01\n"


def test_several_lines_in_one_write_answer_in_order() -> None:
    with running_emulator() as emu, client_of(emu) as ctl:
        closed_loop(emu.device)
        answers = ctl.link.transact([b"TMN? 1\n", b"MOV 1 2.5\n", b"MOV? 1\n", b"ERR?\n"], 3)
        assert answers == [["1=0.000000000e+00"], ["1=2.500000000e+00"], ["0"]]


def test_single_byte_commands_on_the_wire() -> None:
    with running_emulator() as emu, raw_socket(emu) as sock:
        emu.device.servo.stop()  # freeze the plant: the axis cannot reach its target
        sock.sendall(bytes([7]))
        assert read_until(sock, b"\n") == b"\xb1\n"
        sock.sendall(bytes([5]))
        assert read_until(sock, b"\n") == b"0\n"
        sock.sendall(b"SVO 1 1 2 1 3 1\nMOV 1 5 3 5\n" + bytes([5]))
        assert read_until(sock, b"\n") == b"5\n"  # axes 1 and 3: bits 0 and 2
        sock.sendall(bytes([24]) + b"ERR?\n")  # #24 answers nothing: ERR? comes first
        assert read_until(sock, b"\n") == b"10\n"


def test_spa_echoes_the_id_in_the_devices_form_or_as_asked() -> None:
    with running_emulator() as emu, raw_socket(emu) as sock:
        sock.sendall(b"SPA? 1 0x0E000200 2 0x07000900\n")
        # As a real E-727 does: lower case, no leading zero, 20 kHz, ten digits.
        assert (
            read_until(sock, b"\n")
            == b"1 0xe000200=5.000000000e-05 \n2 0x7000900=2.000000000e-02\n"
        )
        sock.sendall(b"SPA? 1 234881536\n")  # EPICS motorPIGCS2 asks in decimal
        assert read_until(sock, b"\n") == b"1 0xe000200=5.000000000e-05\n"
    with running_emulator(firmware=Firmware(spa_echo="asked")) as emu, raw_socket(emu) as sock:
        sock.sendall(b"SPA? 1 0x0E000200\n")
        assert read_until(sock, b"\n") == b"1 0x0E000200=5.000000000e-05\n"


def test_one_client_at_a_time() -> None:
    with running_emulator() as emu, client_of(emu) as ctl:
        assert ctl.identify()
        with socket.create_connection(("127.0.0.1", emu.port), timeout=2.0) as second:
            second.settimeout(2.0)
            assert second.recv(1) == b""  # accepted and closed at once
        assert ctl.axes() == ("1", "2", "3")  # the first client is untouched


def test_a_runaway_answer_is_refused_before_it_fills_the_memory() -> None:
    from server.gcs.framing import MAX_ANSWER_BYTES, AnswerBuffer

    buf = AnswerBuffer()
    chunk = b"1=0.0 \n" * 1000  # continuation lines: the answer goes on and on

    fed = 0
    while fed + len(chunk) <= MAX_ANSWER_BYTES:  # up to the cap: still one unfinished answer
        buf.feed(chunk)
        fed += len(chunk)
        assert buf.next_answer() is None
    buf.feed(chunk)
    with pytest.raises(ProtocolError, match="answer longer than"):
        buf.next_answer()
    buf.feed(b"1=2.0\n")  # and the next answer reads normally
    assert buf.next_answer() == ["1=2.0"]
