"""The GCS-like command line: each line becomes the REST calls a script would make, and is
answered as a controller would; history with the arrow keys, macros as buttons."""

from __future__ import annotations

import pytest
from browser_console import Console
from playwright.sync_api import expect

pytestmark = [pytest.mark.browser, pytest.mark.without_3d_view]


def _send(c: Console, line: str) -> None:
    c.page.get_by_label("Command", exact=True).fill(line)
    c.page.get_by_label("Command", exact=True).press("Enter")


def _last(c: Console, n: int = 1) -> list[str]:
    lines: list[str] = c.page.locator("#cmd-out > div").evaluate_all(
        "els => els.map(e => e.textContent)"
    )
    return lines[-n:]


def test_moves_and_queries_answer_like_a_controller(console: Console) -> None:
    out = console.page.get_by_label("Command output")
    _send(console, "MOV x 1.5 gamma -400")
    s = console.wait_for(lambda s: s["setpoint"]["x_um"] == 1.5 and s["on_target"])
    assert (s["setpoint"]["y_um"], s["setpoint"]["gamma_urad"]) == (0.0, -400.0)  # y kept
    _send(console, "mvr y -0.25")
    s = console.wait_for(lambda s: s["setpoint"]["y_um"] == -0.25 and s["on_target"])
    _send(console, "MOV? x y gamma")
    expect(out).to_contain_text("gamma=-400.000")
    assert _last(console, 3) == ["x=1.5000", "y=-0.2500", "gamma=-400.000"]
    _send(console, "POS? x")
    expect(out).to_contain_text("> POS? x")
    (pos,) = _last(console)
    measured = console.state()["measured"]["x_um"]
    assert pos.startswith("x=")
    assert abs(float(pos[2:]) - measured) < 0.2  # the probes' reading, noise and all
    _send(console, "ONT? 1 2 3")  # GCS's axis numbers name the same axes
    expect(out).to_contain_text("> ONT? 1 2 3")
    assert _last(console, 3) == ["x=1", "y=1", "gamma=1"]
    _send(console, "SVO?")
    expect(out).to_contain_text("> SVO?")
    assert _last(console, 3) == ["x=0", "y=0", "gamma=0"]  # the end-effector loop is open


def test_errors_are_kept_until_err_reads_them(console: Console) -> None:
    out = console.page.get_by_label("Command output")
    _send(console, "ERR?")
    expect(out).to_contain_text("> ERR?")
    assert _last(console) == ["0"]
    _send(console, "MOV x 40")  # beyond the stroke: refused whole, as GCS error 7
    expect(out).to_contain_text("(error 7: position out of limits; unreachable pose: PZT")
    assert console.state()["setpoint"]["x_um"] == 0.0
    _send(console, "FOO 1")
    expect(out).to_contain_text("(error 2: unknown command;")
    _send(console, "MOV z 1")
    expect(out).to_contain_text("(error 15: invalid axis identifier;")
    _send(console, "ERR?")  # the last error, then cleared by reading it
    _send(console, "ERR?")
    expect(out).to_contain_text("> ERR?")
    assert _last(console, 4) == ["> ERR?", "15", "> ERR?", "0"]
    _send(console, "STP")
    console.wait_for(lambda s: s["halted"])
    _send(console, "MVR x 0.1")  # halted: the servo is off for motion
    expect(out).to_contain_text("(error 5:")
    expect(out).to_contain_text("press Reset to resume")
    assert "/api/" not in (out.text_content() or "")


def test_history_and_macros(console: Console) -> None:
    page = console.page
    field = page.get_by_label("Command", exact=True)
    _send(console, "MOV x 0.5")
    _send(console, "POS? x")
    field.press("ArrowUp")
    expect(field).to_have_value("POS? x")
    field.press("ArrowUp")
    expect(field).to_have_value("MOV x 0.5")
    field.press("ArrowDown")
    expect(field).to_have_value("POS? x")
    page.reload()  # the history is this browser's
    page.get_by_label("Command", exact=True).press("ArrowUp")
    expect(page.get_by_label("Command", exact=True)).to_have_value("POS? x")
    page.get_by_role("button", name="Macro ONT?", exact=True).click()
    expect(page.get_by_label("Command output")).to_contain_text("> ONT?")
    page.get_by_label("Command", exact=True).fill("MOV? gamma")
    page.get_by_role("button", name="Save as macro").click()
    page.get_by_role("button", name="Macro MOV? gamma", exact=True).click()
    expect(page.get_by_label("Command output")).to_contain_text("gamma=-380.000")
    page.get_by_role("button", name="Forget macro MOV? gamma").click()
    expect(page.get_by_role("button", name="Macro MOV? gamma", exact=True)).to_have_count(0)
    console.screenshot("command-line")
