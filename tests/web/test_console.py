"""What an operator does in the console, checked in a real browser against the live stage."""

from __future__ import annotations

import io
import time
from typing import Any

import numpy as np
import pytest
from browser_console import Console, open_console
from matplotlib import image
from playwright.sync_api import expect

pytestmark = pytest.mark.browser

STEP_UM = 0.1  # the page's default x-y step
STEP_URAD = 10.0


def _canvas(c: Console) -> Any:
    frame = c.page.frame_locator("#view3d")
    expect(frame.get_by_text("Connected", exact=True)).to_be_visible(timeout=20_000)
    canvas = frame.locator("canvas[data-engine^='three.js']").first
    expect(canvas).to_be_visible()
    # Clicks on the canvas are forced: Playwright's "stable" check (two animation frames
    # with the same box) never completed on the software-rendered view on this loaded
    # machine, with the old page layout as with this one, though the box does not move.
    return frame, canvas


def _pixels(png: bytes) -> np.ndarray:
    rgb: np.ndarray = image.imread(io.BytesIO(png), format="png")[..., :3]
    return rgb


def _repeats_while_held(c: Console, steps: int = 4, step_um: float = 0.01) -> None:
    """Wait until a held jog has repeated: by events, not by a fixed sleep, since a page
    sharing its process with the software-rendered 3D view may lag on a loaded machine."""
    c.wait_for(lambda s: s["setpoint"]["x_um"] > (steps - 0.5) * step_um, timeout_s=15)


def _steady(c: Console, key: str, axis: str, settle_s: float = 0.6) -> float:
    """The setpoint's value on one axis once nothing has changed it for settle_s."""
    last = c.state()[key][axis]
    while True:
        time.sleep(settle_s)
        now = c.state()[key][axis]
        if now == last:
            return float(now)
        last = now


def test_page_loads_without_console_errors(console: Console) -> None:
    page = console.page
    expect(page.get_by_role("button", name="HALT")).to_be_visible()
    expect(page.locator("#sp-g")).to_have_text("-380.00")
    expect(page.locator("#me-x")).not_to_have_text("—")
    _canvas(console)
    time.sleep(1.0)  # let late errors (websocket, WebGL) surface
    console.screenshot("console")
    assert console.errors == []


def test_3d_canvas_is_not_blank(console: Console) -> None:
    _, canvas = _canvas(console)
    time.sleep(1.5)  # a few frames of the render thread
    px = _pixels(canvas.screenshot(path=None))
    console.screenshot("view3d")
    # Not one flat colour: the base, links, PZT stacks and the platform are drawn.
    assert px.std() > 0.05
    distinct = np.unique((px * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(distinct) > 200
    # The dark links and hinges occupy a visible share of the view.
    dark = (px.max(axis=2) < 0.35).mean()
    assert dark > 0.002


@pytest.mark.without_3d_view
def test_jog_buttons_move_the_stage(console: Console) -> None:
    page = console.page
    page.get_by_role("button", name="Jog +x").click()
    console.wait_for(lambda s: abs(s["setpoint"]["x_um"] - STEP_UM) < 1e-9)
    page.get_by_label("step 1 µm").check()
    expect(page.locator("#step-now")).to_have_text("1 µm · 10 µrad")
    page.get_by_role("button", name="Jog −y").click()
    console.wait_for(lambda s: abs(s["setpoint"]["y_um"] + 1.0) < 1e-9)
    page.get_by_role("button", name="Jog −γ").click()
    console.wait_for(lambda s: abs(s["setpoint"]["gamma_urad"] + 380.0 + STEP_URAD) < 1e-9)
    console.wait_for(lambda s: s["on_target"], timeout_s=10)


@pytest.mark.without_3d_view
def test_keys_jog_only_while_the_pad_has_focus(console: Console) -> None:
    page = console.page
    page.locator("h1").click()  # focus outside the pad
    page.keyboard.press("ArrowUp")
    time.sleep(0.5)
    assert console.state()["setpoint"]["y_um"] == 0.0
    page.get_by_label("Jog pad (focus it to use the keyboard)").focus()
    page.keyboard.press("ArrowUp")
    console.wait_for(lambda s: abs(s["setpoint"]["y_um"] - STEP_UM) < 1e-9)
    page.keyboard.press("PageDown")
    console.wait_for(lambda s: abs(s["setpoint"]["gamma_urad"] + 380.0 + STEP_URAD) < 1e-9)
    page.keyboard.press("]")
    expect(page.locator("#step-now")).to_have_text("1 µm · 10 µrad")
    page.keyboard.press("}")
    expect(page.locator("#step-now")).to_have_text("1 µm · 100 µrad")
    page.keyboard.press("ArrowLeft")
    console.wait_for(lambda s: abs(s["setpoint"]["x_um"] + 1.0) < 1e-9)


def test_keys_jog_while_the_3d_view_has_focus(console: Console) -> None:
    page = console.page
    _canvas(console)
    view = page.locator("#view3d").element_handle().content_frame()
    view.evaluate("() => window.focus()")
    page.keyboard.press("ArrowRight")
    console.wait_for(lambda s: abs(s["setpoint"]["x_um"] - STEP_UM) < 1e-9)
    page.keyboard.press("PageUp")
    console.wait_for(lambda s: abs(s["setpoint"]["gamma_urad"] + 380.0 - STEP_URAD) < 1e-9)
    page.keyboard.press("Escape")  # halts from inside the view too
    console.wait_for(lambda s: s["halted"] is True)


@pytest.mark.without_3d_view
def test_hold_to_jog_stops_on_release(console: Console) -> None:
    page = console.page
    page.get_by_label("step 0.01 µm").check()
    page.get_by_role("button", name="Jog +x").hover()
    page.mouse.down()
    _repeats_while_held(console)
    page.mouse.up()
    x = _steady(console, "setpoint", "x_um")
    time.sleep(0.6)
    assert console.state()["setpoint"]["x_um"] == x  # and stopped on release


@pytest.mark.without_3d_view
def test_held_key_stops_when_the_pad_loses_focus(console: Console) -> None:
    page = console.page
    page.get_by_label("step 0.01 µm").check()
    page.get_by_label("Jog pad (focus it to use the keyboard)").focus()
    page.keyboard.down("ArrowRight")
    _repeats_while_held(console)
    page.get_by_label("Target x (µm)").focus()  # blur the pad, the key still down
    x = _steady(console, "setpoint", "x_um")
    page.keyboard.up("ArrowRight")
    time.sleep(0.6)
    assert console.state()["setpoint"]["x_um"] == x


def test_click_on_the_canvas_sets_a_reachable_setpoint(console: Console) -> None:
    _, canvas = _canvas(console)
    box = canvas.bounding_box()
    gamma = 0.5 * sum(console.api("GET", "/api/workspace").json()["gamma_range_urad"])
    # The camera looks at the origin: the canvas centre is near the rest position, and it is
    # the canvas there, not the view's own settings panel floating over it.
    covered = canvas.evaluate(
        "(c) => document.elementFromPoint(c.clientWidth / 2, c.clientHeight / 2) !== c"
    )
    assert not covered, "the view's settings panel covers the centre of the canvas"
    canvas.click(position={"x": box["width"] / 2, "y": box["height"] / 2}, force=True)
    s = console.wait_for(lambda s: abs(s["setpoint"]["gamma_urad"] - gamma) < 0.2)
    sp = s["setpoint"]
    assert (sp["x_um"], sp["y_um"]) != (0.0, 0.0)
    assert abs(sp["x_um"]) < 5.0
    assert abs(sp["y_um"]) < 12.0
    # The page shows it (viser's own 3 s "Setpoint" toast can come and go between two
    # software-rendered frames on a loaded machine: not a check).
    expect(console.page.locator("#sp-x")).to_have_text(
        f"{sp['x_um']:.3f}".replace("-0.000", "0.000")
    )
    console.screenshot("click-reachable")


def test_click_far_out_is_refused_and_nothing_moves(console: Console) -> None:
    frame, canvas = _canvas(console)
    box = canvas.bounding_box()
    before = console.state()["setpoint"]
    # Near the top edge the ray meets the plane some 100 mm away: far beyond the stroke.
    canvas.click(position={"x": box["width"] * 0.75, "y": box["height"] * 0.1}, force=True)
    expect(frame.get_by_text("Setpoint refused")).to_be_visible()
    expect(frame.get_by_text("PZT", exact=False).first).to_be_visible()
    console.screenshot("click-refused")
    time.sleep(0.5)
    assert console.state()["setpoint"] == before


@pytest.mark.without_3d_view
def test_loop_toggle_changes_the_mode(console: Console) -> None:
    switch = console.page.get_by_role("switch", name="End-effector closed loop")
    switch.click()
    console.wait_for(lambda s: s["loop"] == "closed")
    expect(switch).to_have_attribute("aria-checked", "true")
    switch.click()
    console.wait_for(lambda s: s["loop"] == "open")
    expect(switch).to_have_attribute("aria-checked", "false")


@pytest.mark.without_3d_view
def test_halt_is_instant_and_refusals_are_shown(console: Console) -> None:
    page = console.page
    page.get_by_role("button", name="HALT").click()
    console.wait_for(lambda s: s["halted"], timeout_s=2)
    page.get_by_role("button", name="Jog +x").click()
    alert = page.get_by_role("alert")
    expect(alert).to_contain_text("Refused")
    page.get_by_role("button", name="Reset").click()
    console.wait_for(lambda s: not s["halted"])
    page.get_by_label("Target x (µm)").fill("5000")
    page.get_by_role("button", name="Move to target").click()
    expect(alert).to_contain_text(
        "Invalid input: x (µm): Input should be less than or equal to 1000"
    )


@pytest.mark.without_3d_view
def test_dry_run_names_the_limiting_actuator(console: Console) -> None:
    page = console.page
    page.get_by_label("Target x (µm)").fill("40")
    page.get_by_role("button", name="Check target").click()
    expect(page.get_by_label("Check result")).to_contain_text("PZT")
    assert console.state()["setpoint"]["x_um"] == 0.0
    page.get_by_label("Target x (µm)").fill("2")
    page.get_by_role("button", name="Check target").click()
    expect(page.get_by_label("Check result")).to_contain_text("reachable")


@pytest.mark.without_3d_view
def test_three_point_run_fills_the_table(console: Console) -> None:
    page = console.page
    page.get_by_label("Number of points").fill("3")
    page.get_by_role("button", name="Start run").click()
    rows = page.locator("#run-points tbody tr")
    expect(rows).to_have_count(6, timeout=90_000)  # 3 points, open and closed loop
    expect(page.locator("#run-status")).to_contain_text("completed", timeout=30_000)
    means = page.locator("#run-means tbody tr[data-dof='x_um'] td")
    expect(means.nth(2)).to_have_text("0.150")  # the paper's open-loop x
    assert means.nth(0).inner_text() != ""
    assert means.nth(3).inner_text() != ""
    csv_href = page.get_by_role("link", name="CSV").get_attribute("href")
    assert csv_href is not None
    csv = console.api("GET", csv_href)
    assert csv.status_code == 200
    assert len(csv.text.strip().splitlines()) == 1 + 6
    expect(page.locator("#runs tbody tr").first).to_contain_text("completed")
    console.screenshot("run")


def test_a_scripted_move_shows_in_every_page(console: Console) -> None:
    other = console.page.context.new_page()
    other.goto(console.url + "/")
    expect(other.get_by_role("status", name="Connection")).to_have_text("connected")
    r = console.api("POST", "/api/move", x_um=2.5, y_um=-1.25, gamma_urad=-400.0)
    assert r.status_code == 200, r.text
    for page in (console.page, other):
        expect(page.locator("#sp-x")).to_have_text("2.500")
        expect(page.locator("#sp-y")).to_have_text("-1.250")
        expect(page.locator("#sp-g")).to_have_text("-400.00")
    other.close()


def test_held_jog_stops_when_the_stream_drops(browser: Any, live: str) -> None:
    routes: list[Any] = []

    def through(ws: Any) -> None:  # pass /ws through, keeping a handle to cut it
        ws.connect_to_server()
        routes.append(ws)

    c = open_console(
        browser, live, lambda page: page.route_web_socket(_is_stream, through), view3d=False
    )
    try:
        c.page.get_by_label("step 0.01 µm").check()
        c.page.get_by_role("button", name="Jog +x").hover()
        c.page.mouse.down()
        _repeats_while_held(c)
        routes[-1].close()  # the page sees its stream drop, the button still held
        x = _steady(c, "setpoint", "x_um")
        time.sleep(0.6)
        assert c.state()["setpoint"]["x_um"] == x
        c.page.mouse.up()
        expect(c.page.get_by_role("status", name="Connection")).to_have_text("connected")
    finally:
        c.page.context.close()


def _is_stream(url: str) -> bool:
    return url.endswith("/ws")
