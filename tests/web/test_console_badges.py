"""Every badge and pill true within a second of the change it reports: a move settling, a
halt, a loop switch. (A fault and the link's return: test_console_gcs.py; a restart and a
shutdown: test_console_restart.py.) The page's texts are recorded with their wall time as
they change, and compared with the moment the server's state changed."""

from __future__ import annotations

import time

import pytest
from browser_console import Console, said_at, wait_said, watch_texts
from playwright.sync_api import expect

pytestmark = [pytest.mark.browser, pytest.mark.without_3d_view]

WITHIN_S = 1.0


def _until(console: Console, predicate: object, timeout_s: float = 10.0) -> float:
    """Wall time at which the server's state first satisfied ``predicate`` (polled)."""
    console.wait_for(predicate, timeout_s)  # type: ignore[arg-type]
    return time.time()


def test_a_settled_move_is_on_target_on_the_page_within_a_second(console: Console) -> None:
    page = console.page
    watch_texts(page)
    page.get_by_label("Target x (µm)").fill("2")
    page.get_by_role("button", name="Move to target").click()
    on = _until(console, lambda s: s["on_target"] and abs(s["setpoint"]["x_um"] - 2) < 1e-9)
    move_id = console.state()["move_id"]
    # The note that said "Moving" says where it is within the second (another message,
    # a reconnect's on a loaded machine, may have followed it since).
    shown = wait_said(page, "ontarget", "on target", on - 0.5)
    assert shown - on < WITHIN_S
    noted = wait_said(page, "message-text", f"Move {move_id} on target", on - 0.5)
    assert noted - on < WITHIN_S
    for axis in ("x", "y", "g"):
        at = said_at(page, f"ont-{axis}", "on target", on - 0.5)
        assert at is not None
        assert at - on < WITHIN_S


def test_a_halt_shows_within_a_second_and_says_how_to_recover(console: Console) -> None:
    page = console.page
    watch_texts(page)
    r = console.api("POST", "/api/halt")
    assert r.status_code == 200
    halted = time.time()  # answered once applied
    expect(page.get_by_role("status", name="Stage state")).to_have_text("halted")
    for element, text in (("stagestate", "halted"), ("ontarget", "not servoing"), ("ont-x", "—")):
        at = said_at(page, element, text, halted - 0.5)
        assert at is not None, element
        assert at - halted < WITHIN_S, element
    guide = page.get_by_role("status", name="What to do next")
    expect(guide).to_contain_text("Halted by a script at 127.0.0.1")
    expect(guide).to_contain_text("Motion is refused until Reset")
    page.get_by_role("button", name="Reset").click()
    expect(page.get_by_role("status", name="Stage state")).to_have_text("ready")
    expect(guide).to_be_hidden()  # nothing to recover from


def test_after_a_closed_to_open_switch_the_page_is_on_target_within_a_second(
    console: Console,
) -> None:
    page = console.page
    console.api("PUT", "/api/loop", mode="closed")
    r = console.api("POST", "/api/move", x_um=1.0, y_um=0.5, gamma_urad=-380.0, wait=True)
    assert r.status_code == 200, r.text
    watch_texts(page)
    console.api("PUT", "/api/loop", mode="open")
    switched = time.time()
    expect(page.get_by_role("switch", name="End-effector closed loop")).to_have_attribute(
        "aria-checked", "false"
    )
    # The gauges reach their targets within milliseconds: on target by the window's rule.
    on = _until(console, lambda s: s["loop"] == "open" and s["on_target"], timeout_s=5.0)
    shown = said_at(page, "ontarget", "on target", switched)
    assert shown is not None
    assert shown - on < WITHIN_S
