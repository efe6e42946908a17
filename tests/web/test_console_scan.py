"""The page's scan panel: a refusal in words, a verification with its limits, a scan run to
its end with its per-line error plotted and its files linked."""

from __future__ import annotations

import pytest
from browser_console import Console
from playwright.sync_api import expect

pytestmark = pytest.mark.browser


@pytest.mark.without_3d_view
def test_the_scan_panel_verifies_refuses_in_words_and_runs_a_scan(console: Console) -> None:
    page = console.page
    panel = page.locator("#scan-panel")
    page.get_by_label("Scan lines").fill("4")
    page.get_by_label("Points per line").fill("40")
    page.get_by_label("Line rate (lines/s)").fill("2000")
    page.get_by_role("button", name="Verify scan").click()
    verdict = panel.locator('[data-role="verdict"]')
    expect(verdict).to_contain_text("Refused")
    expect(verdict).to_contain_text("times slower")
    expect(verdict).to_contain_text("limits used: stroke 0.0…10.0 µm")
    expect(panel.locator('[data-role="violations"] li').first).to_contain_text("PZT")

    page.get_by_label("Line rate (lines/s)").fill("10")
    page.get_by_role("button", name="Verify scan").click()
    expect(verdict).to_contain_text("Verified: the stage can follow this path")
    expect(verdict).to_contain_text("worst:")

    page.get_by_role("button", name="Start scan").click()
    progress = panel.locator('[data-role="progress"]')
    expect(progress).to_contain_text("completed", timeout=90_000)
    expect(progress).to_contain_text("RMS tracking error")
    expect(panel.locator('[data-role="plot"] canvas').first).to_be_visible()
    expect(panel.get_by_role("link", name="CSV")).to_have_attribute("href", "/api/scans/1/csv")
    assert console.api("GET", "/api/scans/1").json()["status"] == "completed"
    console.screenshot("scan-panel")
