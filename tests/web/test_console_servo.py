"""The servo per PZT on the page: its state read back from the stage, a switch live only
while halted, Reset refused in words while a servo is off, and the way back."""

from __future__ import annotations

from typing import Any

import pytest
from browser_console import open_console
from playwright.sync_api import expect

pytestmark = [pytest.mark.browser, pytest.mark.without_3d_view]


@pytest.mark.timeout(300)
def test_the_operator_switches_a_servo_off_and_on_from_the_page(browser: Any, live: str) -> None:
    c = open_console(browser, live, view3d=False)
    try:
        page = c.page
        pzt2 = page.get_by_role("button", name="PZT2 servo")
        expect(pzt2).to_have_text("on")
        expect(pzt2).to_be_disabled()  # not halted: nothing to switch
        page.get_by_role("button", name="HALT").first.click()
        expect(pzt2).to_be_enabled()
        pzt2.click()
        expect(pzt2).to_have_text("off (voltage)")
        assert c.api("GET", "/api/state").json()["actuators"]["servo_on"] == [True, False, True]
        expect(
            page.get_by_role("list", name="Event log").locator(":scope > li").first
        ).to_contain_text("switched the servo of PZT2 off")
        page.get_by_role("button", name="Reset").first.click()
        expect(page.get_by_role("alert")).to_contain_text("servo of PZT 2 is off")
        pzt2.click()
        expect(pzt2).to_have_text("on")
        page.get_by_role("button", name="Reset").first.click()
        expect(pzt2).to_be_disabled()
    finally:
        c.page.context.close()
        c.api("PUT", "/api/servo", pzt=[1, 2, 3], on=True)
        c.api("POST", "/api/reset")
