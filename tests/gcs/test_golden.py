"""The client against answers real controllers gave (published strings, quoted as facts in
``gcs_fixtures``): a replayed E-727 over TCP, the forms a parameter id comes back in, and
numbers in any float form, with property tests of the round trips."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from server.gcs import Connection, Controller
from server.gcs import controller as q
from server.gcs.errors import ProtocolError, UnknownCommandError
from server.gcs.framing import parse_float, parse_keyed
from server.gcs.learn import SENTINEL
from server.gcs.params import SERVO_CYCLE, format_param_id, param_id, parse_spa
from tests.gcs.fixtures import (
    BLISS_MOV_ANSWER,
    BLISS_RANGE_ANSWER_ID,
    E727_IDN,
    E727_POS_ANSWER,
    E727_SERVO_CYCLE_ANSWER,
    replayed_controller,
)

E727 = {
    "*IDN?": E727_IDN,
    "SPA? 1 0x0E000200": E727_SERVO_CYCLE_ANSWER,
    "POS? 1": E727_POS_ANSWER,
    "MOV? 1": BLISS_MOV_ANSWER,
}


def test_a_replayed_e727_connects_where_the_text_comparison_refused_it() -> None:
    with replayed_controller(E727) as port:
        link = Connection("127.0.0.1", port, timeout_s=0.5)
        link.connect()
        try:
            ctl = Controller(link)
            assert ctl.identify() == E727_IDN
            assert ctl.servo_cycle_s("1") == 4.999999874e-05  # 20 kHz, not 10
            assert ctl.ask(q.positions(["1"])) == {"1": 18.8324604}
            assert ctl.ask(q.targets(["1"])) == {"1": -84.5709419}
            with pytest.raises(UnknownCommandError):  # what it was not recorded answering
                ctl.ask(q.overflow(["1"]))
        finally:
            link.close()


def test_a_probe_of_a_replayed_e727_tells_answered_from_unknown_without_a_timeout() -> None:
    with replayed_controller(E727) as port:
        link = Connection("127.0.0.1", port, timeout_s=5.0)
        link.connect()
        try:
            got = link.probe([b"POS? 1\n", b"HDR?\n", b"SPA? 1 0x0E000200\n"], SENTINEL, [E727_IDN])
        finally:
            link.close()
    assert [(p.command, p.ok, p.code) for p in got] == [
        ("POS? 1", True, 0),
        ("HDR?", False, 2),
        ("SPA? 1 0x0E000200", True, 0),
    ]
    assert got[0].raw == (E727_POS_ANSWER + "\n").encode()
    assert got[1].lines is None


@pytest.mark.parametrize(
    ("asked", "answer"),
    [
        ("0x0E000200", E727_SERVO_CYCLE_ANSWER),  # the E-727's own echo
        ("0x0E000200", "1 0x0E000200=4.999999874e-05"),  # echoed as asked
        ("0x0E000200", "1 0XE000200=4.999999874e-05"),
        ("234881536", "1 234881536=4.999999874e-05"),  # EPICS motorPIGCS2 asks in decimal
        ("234881536", E727_SERVO_CYCLE_ANSWER),
    ],
)
def test_spa_ids_are_compared_as_numbers(asked: str, answer: str) -> None:
    values = parse_spa([answer], [("1", param_id(asked))])
    assert parse_float(values[("1", SERVO_CYCLE)], "SPA?") == 4.999999874e-05


def test_a_range_parameter_echoed_without_its_leading_zero() -> None:
    line = f"1 {BLISS_RANGE_ANSWER_ID}=1.000000000e+02"  # bliss pi_gcs.py: SPA? 1 0x07000000
    assert parse_spa([line], [("1", 0x07000000)]) == {("1", 0x07000000): "1.000000000e+02"}
    with pytest.raises(ProtocolError, match="asked"):
        parse_spa([line], [("1", 0x07000001)])  # a different id is still refused
    with pytest.raises(ProtocolError, match="parameter id"):
        parse_spa(["1 0xZZ=1"], [("1", 0x07000000)])


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("1.883246040e+01", 18.8324604),
        ("-8.45709419e+01", -84.5709419),
        ("5", 5.0),
        ("5.", 5.0),
        ("+5.0E+00", 5.0),
        (" 2.5 ", 2.5),
        ("4.999999874e-05", 4.999999874e-05),
        ("-0.0", 0.0),
        ("1e3", 1000.0),
    ],
)
def test_numbers_in_any_float_form(text: str, value: float) -> None:
    assert parse_float(text, "x") == value
    assert parse_keyed([f"1={text}"], ["1"]) == {"1": text.strip()}


def test_garbage_is_not_a_number() -> None:
    with pytest.raises(ProtocolError, match="not a number"):
        parse_float("1,5", "POS? 1")


@given(st.integers(min_value=0, max_value=0xFFFFFFFF))
def test_a_parameter_id_survives_every_spelling(param: int) -> None:
    for text in (format_param_id(param), f"{param:#x}", f"0X{param:X}", str(param)):
        assert param_id(text) == param
    answer = f"1 {param:#x}=0"  # as an E-727 echoes it
    assert list(parse_spa([answer], [("1", param)])) == [("1", param)]


@given(st.floats(min_value=-1e300, max_value=1e300, allow_subnormal=False))
def test_a_number_survives_the_forms_controllers_write(value: float) -> None:
    assert parse_float(repr(value), "x") == value
    for digits in (7, 10, 17):  # the first emulator, an E-727, exact
        text = f"{value:.{digits - 1}e}"
        assert math.isclose(parse_float(text, "x"), value, rel_tol=10 ** (1 - digits), abs_tol=0)
        assert parse_float(text.upper(), "x") == parse_float(text, "x")
