"""``microstage gcs survey``: read-only (the emulator logs every command it got, and not one
is a set command), the raw bytes of every answer, 1 000 timed ticks, what it finds."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from server.cli import main
from server.emulator import EmulatedController, Firmware
from server.gcs.params import ANALOG_TARGET
from server.gcs.survey import is_query, survey, survey_queries
from tests.gcs.fixtures import running_emulator

QUERIES = {"#5", "#7", "#9"}


def _only_queries(device: EmulatedController) -> None:
    assert device.received, "the emulator logged no command"
    for line in device.received:
        mnemonic = line.split()[0].upper()
        assert mnemonic.endswith("?") or mnemonic in QUERIES, f"a set command was sent: {line}"
    assert not [m for m in device.counts if not (m.endswith("?") or m in QUERIES)]


def test_the_survey_sends_no_set_command_and_keeps_every_answers_bytes() -> None:
    with running_emulator() as emu:
        report = survey("127.0.0.1", emu.port, timeout_s=2.0, ticks=1000)
        _only_queries(emu.device)
        assert emu.device.execute("SVO? 1 2 3") == ["1=0", "2=0", "3=0"]  # left as it was
    answers = {a["command"]: a for a in report["answers"]}  # type: ignore[attr-defined, index]
    assert answers["SPA? 1 0x0E000200"]["raw"] == "1 0xe000200=5.000000000e-05\n"
    assert answers["SAI?"]["raw"] == "1 \n2 \n3\n"
    assert answers["#7"]["raw"] == "\xb1\n"  # the byte 0xB1, one character per byte
    assert answers["CST?"]["answered"] is False  # unknown here: no answer, error 2
    assert answers["CST?"]["error"] == 2
    ticks = report["ticks"]
    assert ticks["ticks"] == 1000  # type: ignore[index]
    assert ticks["round_trips_per_tick"] == 1.0  # type: ignore[index]
    findings = report["findings"]
    assert findings["unsafe"] == []  # type: ignore[index]
    assert findings["servo_cycle_s"] == 5e-05  # type: ignore[index]
    assert findings["record_trigger"]["trigger"] == 4  # type: ignore[index]
    assert findings["loop_rate_hz"] > 0  # type: ignore[index, operator]
    json.dumps(report)  # one JSON document


def test_the_survey_finds_what_the_console_would_refuse() -> None:
    unsafe = Firmware(analog_inputs=False, parameters={("1", ANALOG_TARGET): 4.0})
    with running_emulator(firmware=unsafe) as emu:
        report = survey("127.0.0.1", emu.port, timeout_s=2.0, ticks=20)
        _only_queries(emu.device)
    reasons = " ".join(report["findings"]["unsafe"])  # type: ignore[index]
    assert "0x06000500 of axis 1 is 4" in reasons
    assert "no analog input on channel(s) 4, 5, 6" in reasons


def test_the_cli_writes_the_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "survey.json"
    with running_emulator() as emu:
        address = f"127.0.0.1:{emu.port}"
        assert (
            main(["gcs", "survey", "--gcs-address", address, "--out", str(out), "--ticks", "50"])
            == 0
        )
        _only_queries(emu.device)
    report = json.loads(out.read_text())
    assert report["survey"]["address"] == address
    printed = capsys.readouterr().out
    assert f"wrote {out}" in printed
    assert "E-727.3CDA" in printed
    assert main(["gcs", "survey", "--gcs-address", "host:nope", "--out", str(out)]) == 2
    assert "port" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("line", "query"),
    [
        (b"POS? 1 2 3\n", True),
        (b"MOV 1 2\n", False),
        (b"SPA 1 0x07000900 1\n", False),
        (b"ATZ\n", False),
        (bytes([5]), True),
        (bytes([24]), False),
        (b"POS? 1\nMOV 1 1\n", False),
        (b"POS? 1", False),
    ],
)
def test_is_query(line: bytes, query: bool) -> None:
    assert is_query(line) is query


def test_every_survey_line_is_a_query() -> None:
    lines = survey_queries(("1", "2", "3"), ("4", "5", "6"))
    assert all(is_query(line) for line in lines)
    assert len(set(lines)) == len(lines)
