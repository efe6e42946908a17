"""Control in the page: who holds it in the header, a name per page, taking and giving it
up, the one who lost it told, and the way back after a HALT visible to every operator."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest
from browser_console import Console, open_console
from playwright.sync_api import expect

pytestmark = [pytest.mark.browser, pytest.mark.without_3d_view]


@pytest.fixture
def two(browser: Any, live: str) -> Iterator[tuple[Console, Console]]:
    """Two operators' browsers (their own storage and cookies) on the same console."""
    a = open_console(browser, live, view3d=False)
    b = open_console(browser, live, view3d=False)
    yield a, b
    for c in (a, b):
        c.page.context.close()
    a.api("POST", "/api/control/claim", force=True)  # back to the scripts of the next test


def _take(c: Console, name: str) -> None:
    c.page.get_by_label("Your name").fill(name)
    c.page.get_by_role("button", name="Take control").click()


@pytest.mark.timeout(300)  # two pages, on a shared 2-core machine
def test_control_is_seen_taken_and_released_and_the_loser_is_told(
    two: tuple[Console, Console],
) -> None:
    a, b = two
    _take(a, "alice")
    pill_a = a.page.get_by_role("button", name="Control", exact=True)
    pill_b = b.page.get_by_role("button", name="Control", exact=True)
    expect(pill_a).to_have_text("control: you (alice)")
    assert a.api("GET", "/api/control").json()["holder"] == "alice"
    expect(pill_b).to_have_text("control: alice")
    guide_b = b.page.get_by_role("status", name="What to do next")
    expect(guide_b).to_contain_text("alice is in control: you can watch and HALT")
    # Refused in operators' words: what to press, not which route to call.
    b.page.get_by_role("button", name="Jog +x").click()
    alert_b = b.page.get_by_role("alert")
    expect(alert_b).to_contain_text("alice is in control; press Take control to act")
    assert "/api/" not in (alert_b.text_content() or "")
    # bob names himself and takes control from alice, who is told at once.
    b.page.get_by_label("Your name").fill("bob")
    expect(b.page.get_by_role("button", name="Take control from alice")).to_be_visible()
    b.page.get_by_role("button", name="Take control from alice").click()
    expect(pill_b).to_have_text("control: you (bob)")
    expect(pill_a).to_have_text("control: bob")
    expect(a.page.get_by_role("alert")).to_contain_text("bob took control from you at")
    expect(a.page.get_by_label("Control note")).to_contain_text("bob took it from you at")
    expect(
        a.page.get_by_role("list", name="Event log").locator(":scope > li").first
    ).to_contain_text("bob took control from alice")
    a.screenshot("control-lost")
    b.page.get_by_role("button", name="Release control").click()
    expect(pill_b).to_have_text("control: free")
    expect(pill_a).to_have_text("control: free")
    assert b.api("GET", "/api/control").json()["holder"] is None


@pytest.mark.timeout(300)
def test_after_a_halt_every_operator_sees_how_to_recover(two: tuple[Console, Console]) -> None:
    a, b = two
    _take(a, "alice")
    expect(b.page.get_by_role("button", name="Control", exact=True)).to_have_text("control: alice")
    b.page.get_by_role("button", name="HALT").click()  # anyone may halt
    b.wait_for(lambda s: s["halted"])
    guide_b = b.page.get_by_role("status", name="What to do next")
    expect(guide_b).to_contain_text("Motion is refused until Reset")
    expect(guide_b).to_contain_text("alice holds control: press Take control first")
    guide_a = a.page.get_by_role("status", name="What to do next")
    expect(guide_a).to_contain_text("Halted by a page at 127.0.0.1")
    assert "Take control" not in (guide_a.text_content() or "")  # alice holds it already
    b.screenshot("halted-recover")
    b.page.get_by_role("button", name="Reset").click()  # refused: alice is in control
    expect(b.page.get_by_role("alert")).to_contain_text("press Take control to act")
    _take(b, "bob")
    expect(b.page.get_by_role("button", name="Control", exact=True)).to_have_text(
        "control: you (bob)"
    )
    b.page.get_by_role("button", name="Reset").click()
    expect(b.page.get_by_role("status", name="Stage state")).to_have_text("ready")
    expect(a.page.get_by_role("status", name="Stage state")).to_have_text("ready")
    b.page.get_by_role("button", name="Release control").click()
    expect(b.page.get_by_role("button", name="Control", exact=True)).to_have_text("control: free")


@pytest.mark.timeout(300)
def test_a_read_of_control_answered_after_a_newer_event_does_not_undo_it(
    browser: Any, live: str
) -> None:
    """The page reads control as its stream goes live, while events already flow: an answer
    that comes back after a control event is older than the event, and is read again."""
    held: list[tuple[Any, Any]] = []
    reads: list[str] = []

    def hold_the_first_read(route: Any) -> None:
        if route.request.method != "GET":
            route.continue_()
            return
        reads.append(route.request.url)
        if held:
            route.continue_()
        else:
            held.append((route, route.fetch()))  # answered now, delivered after the claim

    a = open_console(browser, live, view3d=False)
    b = open_console(
        browser, live, lambda page: page.route("**/api/control", hold_the_first_read), view3d=False
    )
    try:
        deadline = time.monotonic() + 30
        while not held:
            assert time.monotonic() < deadline, "page b never read control"
            b.page.wait_for_timeout(20)
        _take(a, "alice")
        pill_b = b.page.get_by_role("button", name="Control", exact=True)
        expect(pill_b).to_have_text("control: alice")  # the event
        route, answer = held[0]
        assert answer.json()["holder"] != "alice"  # the read was answered before the claim
        route.fulfill(response=answer)
        while len(reads) < 2:
            assert time.monotonic() < deadline + 30, "the stale answer was not read again"
            b.page.wait_for_timeout(20)
        expect(pill_b).to_have_text("control: alice")
    finally:
        for c in (a, b):
            c.page.context.close()
        a.api("POST", "/api/control/claim", force=True)
