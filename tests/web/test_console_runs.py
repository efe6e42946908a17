"""The page starts any of the paper's protocols, follows it, and shows its result."""

from __future__ import annotations

import pytest
from browser_console import Console
from playwright.sync_api import expect

pytestmark = pytest.mark.browser


@pytest.mark.without_3d_view
def test_a_calibration_run_from_the_page_reports_its_validation(console: Console) -> None:
    page = console.page
    page.get_by_label("Run kind").select_option("calibrate")
    page.get_by_role("button", name="Start run").click()
    status = page.locator("#run-status")
    expect(status).to_contain_text("(calibrate)")
    expect(status).to_contain_text("completed", timeout=90_000)
    expect(status).to_contain_text("held-out open-loop error, eq. 5 → identified")
    runs = console.api("GET", "/api/runs").json()
    assert runs[0]["kind"] == "calibrate"
    assert runs[0]["status"] == "completed"
    expect(page.get_by_label("Past runs")).to_contain_text("calibrate: completed")
    console.screenshot("run-calibrate")


@pytest.mark.without_3d_view
def test_a_sweep_run_from_the_page_fills_its_points(console: Console) -> None:
    page = console.page
    page.get_by_label("Run kind").select_option("sweep")
    page.get_by_role("button", name="Start run").click()
    expect(page.locator("#run-status")).to_contain_text("completed", timeout=60_000)
    run = console.api("GET", "/api/runs").json()[0]
    assert run["kind"] == "sweep"
    assert run["points_done"] >= 11  # 0 … 10 µm in 1 µm steps
