"""The layout: HALT, Reset and the loop switch always fully on screen; the 3D view never
covers a panel or takes its click; the first things to press above the fold."""

from __future__ import annotations

import json
from typing import Any

import pytest
from browser_console import Console, open_console
from playwright.sync_api import expect

pytestmark = pytest.mark.browser

# What the issue saw on the emulated controller: a long fault and a long controller name.
LOST = (
    "NotConnectedError: link to the controller lost: [Errno 104] Connection reset by peer "
    "while reading the answer to TSP? 4 5 6 (the controller closed the connection)"
)
IDENTITY = "(c)2024 Physik Instrumente (PI) GmbH & Co. KG, E-727.3CDA, 0123456789, 01.02.03.04"
SIZES = ({"width": 1280, "height": 800}, {"width": 1920, "height": 1080})


def _faulted_gcs(page: Any) -> None:
    """The page sees a GCS stage with a long name, faulted with a long message: the states
    of /ws rewritten on their way, the health answer replaced."""

    def rewrite(ws: Any) -> None:
        server = ws.connect_to_server()

        def to_page(message: str | bytes) -> None:
            m = json.loads(message)
            if m.get("type") == "state":
                m["data"].update(fault=LOST, halted=True)
            ws.send(json.dumps(m))

        server.on_message(to_page)

    def health(route: Any) -> None:
        body = route.fetch().json()
        body.update(stage="gcs", identity=IDENTITY, status="fault", reason=LOST)
        route.fulfill(json=body)

    page.route_web_socket(lambda url: url.endswith("/ws"), rewrite)
    page.route("**/api/health", health)


def _fully_visible(page: Any, name: str, role: str = "button") -> None:
    box = page.get_by_role(role, name=name).bounding_box()
    width = page.viewport_size["width"]
    assert box is not None, name
    assert box["x"] >= 0, (name, box)
    assert box["x"] + box["width"] <= width, (name, box, width)
    # Not covered: the point at its centre is the control itself.
    hit = page.evaluate(
        "([x, y]) => document.elementFromPoint(x, y).closest('button')?.getAttribute('aria-label')",
        [box["x"] + box["width"] / 2, box["y"] + box["height"] / 2],
    )
    assert hit == name, (name, hit)


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s['width']}x{s['height']}")
def test_halt_reset_and_the_loop_switch_stay_on_screen(
    browser: Any, live: str, size: dict[str, int]
) -> None:
    c = open_console(browser, live, _faulted_gcs, view3d=False)
    page = c.page
    try:
        page.set_viewport_size(size)
        state = page.get_by_role("status", name="Stage state")
        expect(state).to_contain_text("fault: the link to the controller was lost")
        expect(page.get_by_role("status", name="Stage kind")).to_have_text("GCS stage: E-727.3CDA")
        # The longest message the page shows, in the bar.
        page.evaluate(
            "(message) => window.consoleUi.stream.emit('event', {kind: 'fault', "
            "wall_s: Date.now() / 1000, source: 'loop', data: {message}})",
            LOST,
        )
        alert = page.get_by_role("alert")
        expect(alert).to_contain_text("Fault: the link to the controller was lost")
        for name in ("HALT", "Reset"):
            _fully_visible(page, name)
        _fully_visible(page, "End-effector closed loop", role="switch")
        # The title on one line; a cut pill keeps its whole text in its tooltip.
        h1 = page.locator("h1").bounding_box()
        assert h1 is not None
        assert h1["height"] < 30
        title = state.get_attribute("title") or ""
        assert "NotConnectedError" not in title  # worded for operators
        assert "Connection reset by peer" in title
        # The message is one line; "more" shows the whole of it, over the page (no shift).
        top = page.evaluate("() => document.querySelector('main').getBoundingClientRect().top")
        more = page.get_by_role("button", name="Show the whole message")
        if size["width"] < 1500:
            expect(more).to_be_visible()
            more.click()
            expect(page.locator("#message")).to_have_class("message error shown long open")
            assert (
                page.evaluate("() => document.querySelector('main').getBoundingClientRect().top")
                == top
            )
        assert "Connection reset by peer" in (page.locator("#message").get_attribute("title") or "")
        c.screenshot(f"header-fault-{size['width']}")
    finally:
        page.context.close()


def _rects(page: Any) -> dict[str, Any]:
    return page.evaluate(
        """() => {
        const r = (el) => { const b = el.getBoundingClientRect();
          return {x: b.x, y: b.y, r: b.right, b: b.bottom}; };
        return {
          view: r(document.getElementById('view3d')),
          panels: [...document.querySelectorAll('main .panel')].map(r),
          vh: innerHeight,
        };
      }"""
    )


def _overlap(a: dict[str, float], b: dict[str, float]) -> bool:
    return a["x"] < b["r"] and b["x"] < a["r"] and a["y"] < b["b"] and b["y"] < a["b"]


@pytest.mark.timeout(300)
def test_the_3d_view_never_covers_a_panel_or_takes_its_click(console: Console) -> None:
    page = console.page
    frame = page.frame_locator("#view3d")
    expect(frame.get_by_text("Connected", exact=True)).to_be_visible(timeout=30_000)
    for size in SIZES:
        page.set_viewport_size(size)
        height = page.evaluate("document.documentElement.scrollHeight")
        for y in range(0, height, size["height"] // 2):
            page.evaluate(f"window.scrollTo(0, {y})")
            rects = _rects(page)
            for panel in rects["panels"]:
                assert not _overlap(rects["view"], panel), (size, y, rects["view"], panel)
        # A click aimed at a button below the view reaches the button, wherever it is.
        for name in ("Start run", "Show recorder", "Send command"):
            button = page.get_by_role("button", name=name)
            button.evaluate("(b) => b.scrollIntoView({block: 'center'})")
            box = button.bounding_box()
            assert box is not None
            hit = page.evaluate(
                "([x, y]) => document.elementFromPoint(x, y).closest('button')?.ariaLabel",
                [box["x"] + box["width"] / 2, box["y"] + box["height"] / 2],
            )
            assert hit == name, (size, name, hit)
    page.set_viewport_size(SIZES[0])
    page.evaluate("window.scrollTo(0, 0)")
    console.screenshot("layout-view")


@pytest.mark.without_3d_view
def test_hiding_the_view_gives_its_space_back(console: Console) -> None:
    page = console.page
    expect(page.get_by_role("button", name="Show 3D view")).to_be_visible()
    view = page.locator("#view-panel").bounding_box()
    status = page.get_by_role("region", name="Status").bounding_box()
    assert view is not None
    assert status is not None
    assert view["height"] < 60  # a slim bar, not a placeholder of the view's size
    assert status["x"] < 20  # the status panel starts where the view was
    assert status["width"] > 500
    page.get_by_role("button", name="Show 3D view").click()
    expect(page.get_by_role("button", name="Hide 3D view")).to_be_visible()
    shown = page.get_by_role("region", name="Status").bounding_box()
    assert shown is not None
    assert shown["x"] > 300
    page.get_by_role("button", name="Hide 3D view").click()
    expect(page.locator("#top")).to_have_class("top no-view")


def test_the_first_look_has_move_and_the_first_hint_above_the_fold(browser: Any, live: str) -> None:
    """At rest, as after start-up: the hint to leave the rest corner and Move in sight at
    1280x800, with the 3D view shown."""
    c = open_console(browser, live)
    try:
        c.api("POST", "/api/move", x_um=0.0, y_um=0.0, gamma_urad=0.0, wait=True)
        page = c.page
        guide = page.get_by_role("status", name="What to do next")
        expect(guide).to_contain_text("press Move below first")
        fold = page.viewport_size["height"]
        for target in (guide, page.get_by_role("button", name="Move to target")):
            box = target.bounding_box()
            assert box is not None
            assert box["y"] + box["height"] <= fold
        expect(page.get_by_label("3D view legend")).to_contain_text("the stage (true pose)")
        c.screenshot("first-look")
        c.api("POST", "/api/move", x_um=0.0, y_um=0.0, gamma_urad=-380.0)
        expect(guide).to_be_hidden()  # off the corner: nothing more to say
    finally:
        c.page.context.close()
