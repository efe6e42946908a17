"""The runs panel: every protocol with only its own fields and its own plot, followed as it
goes; a calibration applied, shown in the header and reverted from the page."""

from __future__ import annotations

import pytest
from browser_console import Console
from playwright.sync_api import expect

pytestmark = pytest.mark.browser

PROTOCOLS = ("random_points", "step", "sweep", "calibrate")


@pytest.mark.without_3d_view
def test_each_protocol_shows_only_its_own_fields(console: Console) -> None:
    form = console.page.locator("#run-form")
    kind = console.page.get_by_label("Run kind")
    for chosen in PROTOCOLS:
        kind.select_option(chosen)
        for other in PROTOCOLS:
            fs = form.locator(f"fieldset[data-kind='{other}']")
            fields = fs.locator("input, select")
            assert fields.count() >= 3
            if other == chosen:
                expect(fs).to_be_visible()
                for i in range(fields.count()):
                    expect(fields.nth(i)).to_be_enabled()
            else:
                expect(fs).to_be_hidden()
                for i in range(fields.count()):
                    expect(fields.nth(i)).to_be_disabled()  # never sent, never active


@pytest.mark.without_3d_view
def test_a_step_run_has_its_figures_and_its_own_plot(console: Console) -> None:
    page = console.page
    page.get_by_label("Run kind").select_option("step")
    page.get_by_label("Step x (µm)").fill("1")
    page.get_by_label("Step y (µm)").fill("0")
    page.get_by_role("button", name="Start run").click()
    status = page.get_by_label("Run status")
    expect(status).to_contain_text("step response to x 1.000 µm")
    expect(status).to_contain_text("completed", timeout=60_000)
    rows = page.locator("#run-points tbody tr")
    expect(rows).to_have_count(2)  # open and closed loop
    # y did not move: no settle time or overshoot is claimed for it.
    first = rows.first.locator("td")
    expect(first.nth(0)).to_have_text("open")
    expect(first.nth(2)).to_have_text("—")
    expect(first.nth(5)).to_have_text("—")
    run = console.api("GET", "/api/runs").json()[0]
    assert run["kind"] == "step"
    plots = page.get_by_label("Run plot").locator(".plot")
    expect(plots).to_have_count(3)  # x, y, γ from the recorder, from the run's start
    expect(plots.first.locator(".u-legend")).to_contain_text("true (simulator) x (µm)")
    console.screenshot("run-step")


@pytest.mark.without_3d_view
def test_a_sweep_run_plots_figure_5_from_its_result(console: Console) -> None:
    page = console.page
    page.get_by_label("Run kind").select_option("sweep")
    page.get_by_label("Sweep stroke (µm)").fill("4")
    page.get_by_role("button", name="Start run").click()
    expect(page.get_by_label("Run status")).to_contain_text("completed", timeout=60_000)
    run = console.api("GET", "/api/runs").json()[0]
    assert run["kind"] == "sweep"
    assert run["points_done"] == 5  # 0 … 4 µm in 1 µm steps
    plots = page.get_by_label("Run plot").locator(".plot")
    expect(plots).to_have_count(3)
    expect(plots.first).to_contain_text("Figure 5: x (µm) against PZT1")
    expect(plots.first.locator(".u-legend")).to_contain_text("model (eq. 5) x (µm)")
    # The plot's data are the run's result, measured against the strain gauge.
    xs = page.evaluate("() => window.consoleUi.runs.plots[0].data[0]")
    full = console.api("GET", f"/api/runs/{run['id']}").json()
    assert xs == sorted(row[0] for row in full["result"]["l_um"])
    console.screenshot("run-sweep")


@pytest.mark.without_3d_view
def test_a_calibration_is_applied_shown_and_reverted_from_the_page(console: Console) -> None:
    page = console.page
    page.get_by_label("Run kind").select_option("calibrate")
    page.get_by_label("Design points").fill("20")
    page.get_by_label("Held-out points").fill("8")
    page.get_by_role("button", name="Start run").click()
    status = page.get_by_label("Run status")
    expect(status).to_contain_text("(calibrate: calibration: random design, quadratic model")
    expect(status).to_contain_text("completed", timeout=120_000)
    expect(status).to_contain_text("held-out open-loop error, eq. 5 → identified")
    expect(page.get_by_label("Past runs")).to_contain_text("calibration")
    pill = page.get_by_role("status", name="Active model")
    expect(pill).to_have_text("model: eq. 5 (paper)")
    page.get_by_role("button", name="Apply calibration").click()
    expect(pill).to_have_text("model: v1 quadratic")
    assert console.api("GET", "/api/calibration").json()["active"] == 1
    expect(page.locator("#cal-active")).to_contain_text("v1 quadratic")
    expect(page.get_by_role("list", name="Event log")).to_contain_text(
        "put calibration version 1 (quadratic model) in force"
    )
    console.screenshot("calibration")
    page.get_by_role("button", name="Make eq. 5 active").click()
    expect(pill).to_have_text("model: eq. 5 (paper)")
    assert console.api("GET", "/api/calibration").json()["active"] == "eq5"
