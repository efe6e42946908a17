"""The page under a server restart, the 3D view's controls, and the page's responsiveness
with the software-rendered 3D view: the page must never show stale state as live."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from browser_console import (
    PILLS,
    VIEWPORT,
    Console,
    open_console,
    require_chromium,
    texts_between,
    watch_texts,
)
from playwright.sync_api import expect

from server.common.settings import Settings
from server.in_process import create_app
from server.web_process.testing import free_port, serve_in_thread

pytestmark = pytest.mark.browser


def _serve(data: Path, port: int) -> Any:
    return serve_in_thread(create_app(Settings(data_dir=data)), port=port)


@pytest.fixture
def restartable(tmp_path: Path) -> tuple[Path, int]:
    require_chromium()
    return tmp_path, free_port()


@pytest.mark.timeout(300)
def test_server_restart_under_an_open_page(browser: Any, restartable: tuple[Path, int]) -> None:
    data, port = restartable
    url = f"http://127.0.0.1:{port}"
    first = _serve(data, port)
    first.__enter__()
    c = open_console(browser, url)
    page = c.page
    try:
        frame = page.frame_locator("#view3d")
        expect(frame.get_by_text("Connected", exact=True)).to_be_visible(timeout=30_000)
        expect(page.get_by_role("status", name="On target")).to_have_text("on target")
        loads = page.evaluate("() => window.consoleUi.view.loads")
        t_before = page.evaluate("() => window.consoleUi.chart.t.at(-1)")
        expect(page.locator("#move-info")).to_contain_text("samples at")  # the first move's plot
        _wait_for_a_quiet_page(page)
        page.evaluate(
            """() => window.consoleUi.stream.on("stale", () => {
                 window.__greyWallS = Date.now() / 1000;
                 window.__greyText = [document.getElementById("ontarget").textContent,
                   document.querySelector('[aria-label="Stage state"]').textContent];
               })"""
        )
        first.__exit__(None, None, None)  # the server stops under the open page
        gone_wall_s = time.time()  # by now it is gone: its sockets are closed
        page.wait_for_function("() => window.__greyWallS !== undefined", timeout=10_000)
        grey_s = page.evaluate("() => window.__greyWallS") - gone_wall_s
        assert page.evaluate("() => window.__greyText") == ["unknown", "unknown"]
        expect(page.get_by_role("status", name="Connection")).to_have_text("disconnected")
        expect(page.locator("#readouts")).to_have_class("readouts stale")
        expect(page.get_by_role("status", name="Readouts freshness")).to_contain_text("stale")
        c.screenshot("restart-stale")
        with _serve(data, port):  # the same port, a new process state
            expect(page.get_by_role("status", name="Connection")).to_have_text("connected")
            expect(page.get_by_role("status", name="Stage state")).to_have_text("ready")
            expect(page.locator("#readouts")).to_have_class("readouts")
            # The 3D view was reloaded by the page, and is live again.
            assert page.evaluate("() => window.consoleUi.view.loads") == loads + 1
            expect(frame.get_by_text("Connected", exact=True)).to_be_visible(timeout=30_000)
            # The chart holds the new server's clock only: nothing from before the restart.
            t_after = page.evaluate("() => window.consoleUi.chart.t[0]")
            assert t_after < t_before
            # Newest first: the new start comes before the old stop (a 3D view reconnecting
            # may log its own viser_open above both).
            log_items = page.get_by_role("list", name="Event log").locator("li")
            started = log_items.filter(has_text="The console started").first
            expect(started).to_be_visible()
            walls = log_items.evaluate_all(
                "els => els.map(e => [e.textContent, Number(e.dataset.wall)])"
            )
            t_start = max(w for text, w in walls if "The console started" in text)
            t_stop = max(w for text, w in walls if "The console stopped" in text)
            assert t_start > t_stop
            # The last-move plot says it is from before; the new server's move 1 (the same
            # id as the one shown) replaces it once settled.
            info = page.locator("#move-info")
            expect(info).to_contain_text("before the console restarted")
            r = httpx.post(f"{url}/api/move", json={"x_um": 1, "y_um": 0, "gamma_urad": -380})
            assert r.status_code == 200
            expect(page.locator("#sp-x")).to_have_text("1.000")
            expect(info).not_to_contain_text("before", timeout=20_000)
            expect(info).to_contain_text(f"move {r.json()['move_id']},")
            c.screenshot("restart-back")
        print(f"badges grey {grey_s:+.2f} s from the server's end (negative: while stopping)")
        assert grey_s < 1.0  # within the second promised, in the page's own event
    finally:
        page.context.close()


QUIET_JS = """() => new Promise((done) => {
  // Resolves once the page's thread has had no task over 50 ms for a second (up to 20 s).
  let last = performance.now();
  const seen = new PerformanceObserver((l) => {
    if (l.getEntries().length) last = performance.now();
  });
  seen.observe({ entryTypes: ["longtask"] });
  const start = performance.now();
  const check = () => {
    const now = performance.now();
    if (now - last >= 1000 || now - start > 20000) { seen.disconnect(); done(now - start); }
    else setTimeout(check, 100);
  };
  check();
})"""


def _wait_for_a_quiet_page(page: Any) -> None:
    """The operator's case: a view that has been up a while. In its first seconds SwiftShader
    compiles the scene's shaders and holds the page's thread for up to ~0.9 s at a time
    (PerformanceObserver long tasks, measured), and a ``bye`` arriving then waits behind it."""
    page.evaluate(QUIET_JS)


@pytest.mark.timeout(300)  # two pages on software WebGL, on a shared 2-core machine
def test_3d_view_hides_and_each_viewer_keeps_its_factor(console: Console) -> None:
    page = console.page
    frame = page.frame_locator("#view3d")
    expect(frame.get_by_text("Connected", exact=True)).to_be_visible(timeout=30_000)
    other = page.context.new_page()
    other.set_viewport_size(VIEWPORT)
    other.goto(console.url + "/")
    other_frame = other.frame_locator("#view3d")
    expect(other_frame.get_by_text("Connected", exact=True)).to_be_visible(timeout=30_000)
    page.bring_to_front()  # a background tab's viser client may not repaint its panel
    frame.get_by_role("button", name="×30", exact=True).click()
    keys = [_view_key(p) for p in (page, other)]
    deadline = time.monotonic() + 30
    while [_view(console, k)["drawn_factor"] for k in keys] != [30.0, 300.0]:
        assert time.monotonic() < deadline, [_view(console, k) for k in keys]
        page.wait_for_timeout(100)
    expect(frame.get_by_text("Drawn at ×30.", exact=False)).to_be_visible(timeout=30_000)
    other.bring_to_front()
    expect(other_frame.get_by_text("Drawn at ×300.", exact=False)).to_be_visible(timeout=30_000)
    page.bring_to_front()
    other.close()
    page.get_by_role("button", name="Hide 3D view").click()
    assert page.locator("#view3d").get_attribute("src") == "about:blank"
    expect(page.locator("#view-note")).to_contain_text("hidden")
    page.reload()  # remembered in this browser
    expect(page.get_by_role("button", name="Show 3D view")).to_be_visible()
    assert page.locator("#view3d").get_attribute("src") == "about:blank"
    page.get_by_role("button", name="Show 3D view").click()
    expect(frame.get_by_text("Connected", exact=True)).to_be_visible(timeout=30_000)
    # The factor is this browser's, kept across the reload.
    expect(frame.get_by_text("Drawn at ×30.", exact=False)).to_be_visible()


def _view_key(page: Any) -> str:
    src = page.locator("#view3d").get_attribute("src")
    assert src is not None
    assert src.startswith("/viser/v/")
    return str(src.split("/")[3])


def _view(console: Console, key: str) -> dict[str, Any]:
    r = console.api("GET", f"/api/view/{key}")
    return {"status": r.status_code, "drawn_factor": None} if r.status_code != 200 else r.json()


HIDE_JS = """h => { Object.defineProperty(document, 'hidden', {value: h, configurable: true});
                   document.dispatchEvent(new Event('visibilitychange')); }"""


def _frames_in(counter: list[int], c: Console, seconds: float) -> int:
    """viser messages this page's view received over ``seconds`` (a rate, not an absence)."""
    before = counter[0]
    c.page.wait_for_timeout(seconds * 1000)
    return counter[0] - before


def test_view_rate_drops_while_the_tab_is_hidden(console: Console) -> None:
    """Hidden: the page's own viewer gets a frame a second, the view stays loaded; shown:
    the full rate is back at once, with no reload."""
    page = console.page
    received = [0]
    page.on(
        "websocket",
        lambda ws: (
            ws.on("framereceived", lambda _: received.__setitem__(0, received[0] + 1))
            if "/viser/v/" in ws.url
            else None
        ),
    )
    page.reload()  # so the listener sees the view's websocket from its start
    expect(page.frame_locator("#view3d").get_by_text("Connected", exact=True)).to_be_visible(
        timeout=30_000
    )
    src = page.locator("#view3d").get_attribute("src")
    key = _view_key(page)
    shown = console.api("GET", f"/api/view/{key}").json()
    assert (shown["tab_hidden"], shown["effective_rate_hz"]) == (False, 10.0)
    visible_frames = _frames_in(received, console, 3.0)

    page.evaluate(HIDE_JS, True)
    deadline = time.monotonic() + 15
    while not console.api("GET", f"/api/view/{key}").json()["tab_hidden"]:
        assert time.monotonic() < deadline, "the page never told the server its tab is hidden"
        page.wait_for_timeout(100)
    hidden = console.api("GET", f"/api/view/{key}").json()
    assert hidden["effective_rate_hz"] == 1.0
    assert hidden["viewers"] == 1
    f0 = hidden["frames"]
    hidden_frames = _frames_in(received, console, 3.0)
    sent_hidden = console.api("GET", f"/api/view/{key}").json()["frames"] - f0
    assert page.locator("#view3d").get_attribute("src") == src  # loaded all along

    page.evaluate(HIDE_JS, False)
    deadline = time.monotonic() + 15
    while console.api("GET", f"/api/view/{key}").json()["tab_hidden"]:
        assert time.monotonic() < deadline, "the page never told the server its tab shows"
        page.wait_for_timeout(100)
    back_frames = _frames_in(received, console, 3.0)
    print(f"viser messages in 3 s: visible {visible_frames}, hidden {hidden_frames} "
          f"({sent_hidden} frames sent), shown again {back_frames}")  # fmt: skip
    # One message a frame: about 30 in 3 s at 10 Hz; at 1 Hz at most 4 frames fit in 3 s.
    assert sent_hidden <= 4
    assert hidden_frames < visible_frames / 3
    assert hidden_frames < back_frames / 3
    assert page.locator("#view3d").get_attribute("src") == src  # never reloaded


def test_a_stopping_console_never_looks_live_again(
    browser: Any, restartable: tuple[Path, int]
) -> None:
    """While the console stops (its streams get a bye a second before its listener
    closes), the page greys and stays grey: no moment of "connected / on target / ready"."""
    data, port = restartable
    url = f"http://127.0.0.1:{port}"
    first = _serve(data, port)
    first.__enter__()
    c = open_console(browser, url, view3d=False)
    page = c.page
    try:
        expect(page.get_by_role("status", name="Stage state")).to_have_text("ready")
        watch_texts(page)
        start = time.time()
        first.__exit__(None, None, None)
        gone = time.time()
        expect(page.get_by_role("status", name="Connection")).to_have_text("disconnected")
        page.wait_for_timeout(2500)  # the reconnect attempts of the next seconds
        rows = page.evaluate("() => window.__texts")
        # Grey from the first text after the stop that is not "connected": "stage process
        # away" (its stage process stops first) or "disconnected".
        greys = [w for el, t, w in rows if el == "conn" and t != "connected" and w > start]
        assert greys, [r for r in rows if r[2] > start - 1.0]
        grey = min(greys)
        after = {el: texts_between(page, el, grey, time.time()) for el in PILLS}
        assert "connected" not in after["conn"], after
        assert "on target" not in after["ontarget"], after
        assert "ready" not in after["stagestate"], after
        print(f"grey {grey - gone:+.2f} s from the server's end; after it: {after}")
    finally:
        page.context.close()
