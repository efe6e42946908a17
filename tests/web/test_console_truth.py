"""The page tells the truth about the stage: what it is, each axis's state and limits,
who did what, and every refusal; a held jog runs up to the workspace's edge."""

from __future__ import annotations

import re
from typing import Any

import pytest
from browser_console import Console, open_console
from playwright.sync_api import expect

pytestmark = pytest.mark.browser


@pytest.mark.without_3d_view
def test_header_and_axes_show_the_stage_and_its_limits(console: Console) -> None:
    page = console.page
    expect(page.get_by_role("status", name="Stage kind")).to_have_text("simulated stage")
    for axis in ("x", "y", "γ"):
        expect(page.get_by_label(f"{axis} on target")).to_have_text("on target")
    expect(page.locator("#ont-meaning")).to_contain_text("strain gauges")
    # The reach along x is the API's, to the nm, and contains the setpoint.
    reach = console.api("GET", "/api/reach").json()
    x = reach["x_um"]
    expect(page.locator("#rg-x")).to_have_text(f"{x['min']:.3f} … {x['max']:.3f}")
    assert x["min"] < 0.0 < x["max"]
    # Stroke bars read the strain gauges; headroom is volts to the nearer amplifier limit.
    s = console.state()
    hi = reach["stroke_um"][1]
    bar = page.get_by_role("meter", name="PZT1 stroke")
    expect(bar).to_have_attribute("aria-valuemax", f"{hi:g}")
    now = float(bar.get_attribute("aria-valuenow") or "nan")
    assert abs(now - s["actuators"]["measured_um"][0]) < 0.05
    vlo, vhi = reach["voltage_range_v"]
    v = s["actuators"]["voltage_v"][1]
    assert abs(float(page.locator("#hr-1").inner_text()) - min(v - vlo, vhi - v)) < 0.5
    page.get_by_role("switch", name="End-effector closed loop").click()
    expect(page.locator("#ont-meaning")).to_contain_text("eddy-current")
    # Halted, nothing is servoed: no axis claims to be on target or settling.
    console.api("POST", "/api/halt")
    console.wait_for(lambda s: s["halted"])
    expect(page.get_by_role("status", name="On target")).to_have_text("not servoing")
    expect(page.get_by_label("x on target")).to_have_text("—")
    expect(page.get_by_role("status", name="Stage state")).to_have_text("halted")
    console.screenshot("axes-halted")


@pytest.mark.without_3d_view
def test_held_jog_runs_up_to_the_limit(console: Console) -> None:
    page = console.page
    x_max = console.api("GET", "/api/reach").json()["x_um"]["max"]
    r = console.api("POST", "/api/move", x_um=x_max - 2.5, y_um=0.0, gamma_urad=-380.0, wait=True)
    assert r.status_code == 200, r.text
    page.get_by_label("step 1 µm").check()
    page.get_by_role("button", name="Jog +x").hover()
    page.mouse.down()
    s = console.wait_for(lambda s: s["setpoint"]["x_um"] > x_max - 1e-6, timeout_s=20)
    page.mouse.up()
    assert abs(s["setpoint"]["x_um"] - x_max) < 1e-6  # on the edge, not 0.5 µm short of it
    alert = page.get_by_role("alert")
    expect(alert).to_contain_text("x at its limit")
    expect(alert).to_contain_text("PZT")
    assert "Refused" not in alert.inner_text()
    # One more press at the edge is the server's refusal, naming the PZT, in the bar.
    page.get_by_role("button", name="Jog +x").click()
    expect(alert).to_contain_text("Refused")


@pytest.mark.without_3d_view
def test_event_log_says_who_did_what_newest_first_in_sentences(console: Console) -> None:
    page = console.page
    log = page.get_by_role("list", name="Event log")
    rows = log.locator(":scope > li")
    # The 3D view is hidden: no viser_open of this page's own can land above the move.
    r = httpx_move(console, "bench-script")
    assert r.status_code == 200, r.text
    expect(rows.first).to_contain_text(
        "bench-script (a script at 127.0.0.1) moved to x 1.000 µm, y 0.500 µm, γ -380.00 µrad"
    )
    page.get_by_role("button", name="HALT").click()
    expect(rows.first).to_contain_text("A page at 127.0.0.1 (you) pressed HALT")
    page.get_by_role("button", name="Jog +x").click()  # refused while halted
    expect(rows.first).to_contain_text("refused — the stage is halted; press Reset to resume")
    alert = page.get_by_role("alert")
    expect(alert).to_contain_text("Refused: the stage is halted; press Reset to resume")
    # Words for operators: no route, no exception type, no JSON; one format of time.
    texts = rows.evaluate_all("els => els.map(e => e.textContent)")
    for text in [*texts, alert.inner_text()]:
        assert "/api/" not in text, text
        assert "Error:" not in text, text
        assert "{" not in text, text
    times = log.locator(":scope > li > time").evaluate_all("els => els.map(e => e.textContent)")
    assert times
    assert all(re.fullmatch(r"\d\d:\d\d:\d\d", t) for t in times), times
    # A page opened later gets the same history from GET /api/events.
    other = page.context.new_page()
    other.goto(console.url + "/")
    other_log = other.get_by_role("list", name="Event log")
    expect(other_log.locator("li[data-kind='halt']").first).to_contain_text("pressed HALT")
    expect(other_log.locator("li[data-kind='move']").first).to_contain_text("bench-script")
    walls = other_log.locator(":scope > li").evaluate_all("els => els.map(e => e.dataset.wall)")
    stamps = [float(t) for t in walls]
    assert stamps == sorted(stamps, reverse=True)
    console.screenshot("event-log")
    other.close()


def httpx_move(c: Console, who: str) -> object:
    import httpx

    body = {"x_um": 1.0, "y_um": 0.5, "gamma_urad": -380.0}
    return httpx.post(f"{c.url}/api/move", json=body, headers={"X-Client": who}, timeout=10)


@pytest.mark.without_3d_view
def test_messages_do_not_push_the_layout(console: Console) -> None:
    page = console.page
    top = "() => document.querySelector('main').getBoundingClientRect().top + window.scrollY"
    before = page.evaluate(top)
    page.get_by_label("Target x (µm)").fill("5000")
    page.get_by_role("button", name="Move to target").click()
    expect(page.get_by_role("alert")).to_contain_text("Invalid input")
    assert page.evaluate(top) == before


def test_refused_click_in_the_view_shows_in_the_message_bar(console: Console) -> None:
    frame = console.page.frame_locator("#view3d")
    expect(frame.get_by_text("Connected", exact=True)).to_be_visible(timeout=20_000)
    canvas = frame.locator("canvas[data-engine^='three.js']").first
    box = canvas.bounding_box()
    canvas.click(position={"x": box["width"] * 0.75, "y": box["height"] * 0.1}, force=True)
    alert = console.page.get_by_role("alert")
    expect(alert).to_contain_text("Refused (3D view click by")
    expect(alert).to_contain_text("PZT")
    expect(console.page.get_by_role("list", name="Event log").locator("li").first).to_contain_text(
        "3D view click"
    )


@pytest.mark.without_3d_view
def test_saved_positions_are_shared_by_pages_and_relative_moves(
    console: Console, browser: Any
) -> None:
    page = console.page
    page.get_by_label("Position name").fill("centre")
    page.get_by_role("button", name="Save current setpoint").click()
    expect(page.get_by_role("button", name="Go to centre")).to_be_visible()
    saved = console.api("GET", "/api/positions").json()
    assert [(p["name"], p["x_um"], p["gamma_urad"]) for p in saved] == [("centre", 0.0, -380.0)]
    page.get_by_label("Relative x (µm)").fill("1.5")
    page.get_by_label("Relative γ (µrad)").fill("-20")
    page.get_by_role("button", name="Move by").click()
    console.wait_for(lambda s: abs(s["setpoint"]["x_um"] - 1.5) < 1e-9)
    assert abs(console.state()["setpoint"]["gamma_urad"] + 400.0) < 1e-9
    # Another browser (its own storage) sees it: it is kept on the console.
    other = open_console(browser, console.url, view3d=False)
    try:
        console.api("POST", "/api/move", x_um=1.5, y_um=0.0, gamma_urad=-400.0, wait=True)
        other.page.get_by_role("button", name="Go to centre").click()
        console.wait_for(lambda s: s["setpoint"]["gamma_urad"] == -380.0)
        other.page.get_by_role("button", name="Forget centre").click()
        expect(other.page.get_by_role("button", name="Go to centre")).to_have_count(0)
        # The first page hears of it within its refresh (5 s), without a reload.
        expect(page.get_by_role("button", name="Go to centre")).to_have_count(0, timeout=10_000)
    finally:
        other.page.context.close()
    assert console.api("GET", "/api/positions").json() == []


@pytest.mark.without_3d_view
def test_stale_within_a_second_when_the_stream_stops(console: Console) -> None:
    """The stream frozen (no close, as a pulled cable): grey within 1 s, nothing claimed."""
    page = console.page
    # Without the software-rendered view (marked), so the page's timers run when they should.
    expect(page.get_by_role("button", name="Show 3D view")).to_be_visible()
    expect(page.get_by_role("status", name="On target")).to_have_text("on target")
    # The stale moment is brief by design (the page reconnects 250 ms later), so it is
    # caught by the stream's own event, with what the page showed then, in page time.
    page.evaluate(
        """() => {
        const ui = window.consoleUi;
        ui.stream.on("stale", () => {
          window.__stale = {
            ms: performance.now() - window.__frozeMs,
            ontarget: document.getElementById("ontarget").textContent,
            connection: document.querySelector('[aria-label="Connection"]').textContent,
            readouts: document.getElementById("readouts").className,
            x: document.querySelector('[aria-label="x on target"]').textContent,
          };
        });
        window.__frozeMs = performance.now();
        ui.stream.ws.onmessage = null;
      }"""
    )
    page.wait_for_function("() => window.__stale !== undefined", timeout=5000)
    seen = page.evaluate("() => window.__stale")
    assert seen["ms"] < 1000  # within the second promised: 0.8 s of silence, 0.1 s checks
    assert seen["ontarget"] == "unknown"
    assert seen["connection"] == "disconnected"
    assert seen["readouts"] == "readouts stale"
    assert seen["x"] == "?"
    # It reconnects by itself.
    expect(page.get_by_role("status", name="Connection")).to_have_text("connected")
    expect(page.locator("#readouts")).to_have_class("readouts")
