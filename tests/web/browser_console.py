"""A console page under test: its console errors, the live state, screenshots."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import expect

CHROMIUM = Path("/usr/bin/chromium")
VIEWPORT = {"width": 1280, "height": 800}
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def require_chromium(path: Path = CHROMIUM) -> None:
    """Skip when Debian's Chromium is missing, saying how to get it; fail under CI=true."""
    if path.is_file() and os.access(path, os.X_OK):
        return
    why = f"{path} is missing: run `make browser` (apt-get install chromium)"
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"CI requires the browser tests: {why}")
    pytest.skip(why)


SCREENSHOTS = Path(__file__).resolve().parents[2] / "artifacts" / "screenshots"


def screenshots_wanted() -> bool:
    """Pictures only under MICROSTAGE_SCREENSHOTS (``make screenshots``): not checks."""
    return bool(os.environ.get("MICROSTAGE_SCREENSHOTS"))


class Console:
    """A page of the console with the console messages and page errors it produced."""

    def __init__(self, page: Any, url: str) -> None:
        self.page, self.url = page, url
        self.errors: list[str] = []
        page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: self.errors.append(str(e)))

    def state(self) -> dict[str, Any]:
        body: dict[str, Any] = httpx.get(f"{self.url}/api/state", timeout=5).json()
        return body

    def api(self, method: str, path: str, **json: Any) -> httpx.Response:
        return httpx.request(method, f"{self.url}{path}", json=json or None, timeout=30)

    def wait_for(
        self, predicate: Callable[[dict[str, Any]], bool], timeout_s: float = 10
    ) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while True:
            s = self.state()
            if predicate(s):
                return s
            if time.monotonic() > deadline:
                bar = self.page.locator("#message").text_content(timeout=5_000)
                raise AssertionError(
                    f"state never satisfied the condition; the page's message bar: {bar!r};"
                    f" last state: {s}"
                )
            time.sleep(0.05)

    def screenshot(self, name: str) -> Path | None:
        """The whole page as ``artifacts/screenshots/<name>.png`` when MICROSTAGE_SCREENSHOTS
        is set (``make screenshots``); a picture for people, not a check, and with the 3D
        view shown a capture costs seconds of software rendering, so plain test runs skip it."""
        if not screenshots_wanted():
            return None
        SCREENSHOTS.mkdir(parents=True, exist_ok=True)
        path = SCREENSHOTS / f"{name}.png"
        # Grow the viewport to the whole page rather than a full-page capture, which
        # would stitch the sticky header into the middle of the picture.
        size = self.page.viewport_size
        height = self.page.evaluate("document.documentElement.scrollHeight")
        self.page.set_viewport_size({"width": size["width"], "height": max(height, size["height"])})
        time.sleep(0.5)  # the 3D view re-renders at its new size
        # A frame of the software-rendered view can take seconds on a loaded machine.
        self.page.screenshot(path=str(path), timeout=120_000)
        self.page.set_viewport_size(size)
        return path


# The page's own "Hide 3D view", as this browser would remember it (web/js/view3d.js).
HIDE_VIEW_SCRIPT = "if (window === window.top) localStorage.setItem('microstage.view.hidden', '1');"


def open_console(
    browser: Any,
    live: str,
    before_load: Callable[[Any], None] | None = None,
    view3d: bool = True,
) -> Console:
    """A fresh page on the console, the stage reset and moved inside its workspace.

    ``view3d=False`` opens it (and any page of its context) with the 3D view hidden, as
    an operator's choice is remembered: tests of the rest of the page then do not share
    the 2 cores with a software-rendered WebGL view they never look at."""
    context = browser.new_context(viewport=VIEWPORT)
    if not view3d:
        context.add_init_script(HIDE_VIEW_SCRIPT)
    page = context.new_page()
    c = Console(page, live)
    c.api("POST", "/api/reset")
    c.api("PUT", "/api/loop", mode="open")
    r = c.api("POST", "/api/move", x_um=0.0, y_um=0.0, gamma_urad=-380.0, wait=True, timeout_s=10)
    assert r.status_code == 200, r.text
    if before_load is not None:
        before_load(page)
    page.goto(live + "/")
    # On a loaded machine the first state can take a while (the page's modules, a view).
    expect(page.get_by_role("status", name="Connection")).to_have_text("connected", timeout=45_000)
    return c


# Every change of these elements' text, with the page's wall time (Date.now()), recorded by
# a MutationObserver from the moment it is installed: what the page said, and when.
WATCH_JS = """(ids) => {
  window.__texts = window.__texts || [];
  const seen = (el) => window.__texts.push([el.id, el.textContent, Date.now() / 1000]);
  const watch = new MutationObserver((records) => {
    const done = new Set();
    for (const r of records) {
      let el = r.target.nodeType === 1 ? r.target : r.target.parentElement;
      while (el && !ids.includes(el.id)) el = el.parentElement;
      if (el && !done.has(el)) { done.add(el); seen(el); }
    }
  });
  for (const id of ids) {
    const el = document.getElementById(id);
    seen(el);
    watch.observe(el, { childList: true, characterData: true, subtree: true });
  }
}"""

PILLS = [
    "conn",
    "ontarget",
    "stagestate",
    "control-pill",
    "ont-x",
    "ont-y",
    "ont-g",
    "message-text",
]


def watch_texts(page: Any, ids: list[str] | None = None) -> None:
    """Start recording every change of the pills' (or ``ids``') texts."""
    page.evaluate(WATCH_JS, ids or PILLS)


def said_at(page: Any, element_id: str, text: str, after_s: float) -> float | None:
    """When (wall time) the page first showed ``text`` in ``element_id`` at or after
    ``after_s``, counting a text already shown then as shown at ``after_s``."""
    rows: list[tuple[str, str, float]] = page.evaluate("() => window.__texts")
    shown_then = None
    for el, t, wall in rows:
        if el != element_id:
            continue
        if wall <= after_s:
            shown_then = t
        elif t == text:
            return wall
    return after_s if shown_then == text else None


def texts_between(page: Any, element_id: str, since_s: float, until_s: float) -> list[str]:
    """Every text ``element_id`` showed in (since_s, until_s]."""
    rows: list[tuple[str, str, float]] = page.evaluate("() => window.__texts")
    return [t for el, t, wall in rows if el == element_id and since_s < wall <= until_s]


def wait_said(
    page: Any, element_id: str, text: str, after_s: float, timeout_s: float = 15
) -> float:
    """Wait until the page has shown ``text`` in ``element_id`` since ``after_s`` (even if
    another text replaced it since); when it did, as ``said_at``."""
    deadline = time.monotonic() + timeout_s
    while True:
        at = said_at(page, element_id, text, after_s)
        if at is not None:
            return at
        if time.monotonic() > deadline:
            seen = texts_between(page, element_id, after_s, time.time())
            raise AssertionError(f"{element_id} never said {text!r}; it said {seen}")
        time.sleep(0.05)
