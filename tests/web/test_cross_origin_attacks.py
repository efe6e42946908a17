"""Issue 10 in a real browser: a page on another origin (a second loopback server on
another port) tries every attack on the console, and a rebinding name (``evil.test``
resolved to 127.0.0.1 by Chromium) tries to be the console. Nothing moves, nothing is
read; then the console's own page still works.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import pytest
import viser
from browser_console import CHROMIUM, CHROMIUM_ARGS, VIEWPORT, open_console
from playwright.sync_api import expect

pytestmark = pytest.mark.browser
REBIND = "evil.test"  # Chromium resolves it to 127.0.0.1, as a rebinding DNS server would

# Each attack reports what the page could observe; the server's state is the real verdict.
ATTACKS_JS = """
async (target) => {
  const out = {};
  const ws = target.replace("http://", "ws://");
  const post = async (name, path, init) => {
    try {
      await fetch(target + path, { method: "POST", mode: "no-cors", ...init });
      out[name] = "sent";
    } catch (e) { out[name] = "blocked: " + e; }
  };
  await post("halt", "/api/halt", {});
  await post("reset_form", "/api/reset", {
    headers: { "Content-Type": "application/x-www-form-urlencoded" }, body: "a=1" });
  await post("move_text_plain", "/api/move", { headers: { "Content-Type": "text/plain" },
    body: JSON.stringify({ x_um: 1.0, y_um: 1.0, gamma_urad: -300.0 }) });
  await post("run", "/api/runs", { headers: { "Content-Type": "text/plain" },
    body: JSON.stringify({ n: 1, loop: "open" }) });
  try {  // PUT needs a CORS preflight, which the console refuses
    await fetch(target + "/api/loop", { method: "PUT",
      headers: { "Content-Type": "application/json" }, body: JSON.stringify({ mode: "closed" }) });
    out.loop = "answered";
  } catch (e) { out.loop = "blocked"; }
  try { await (await fetch(target + "/api/state")).json(); out.read_state = "read"; }
  catch (e) { out.read_state = "blocked"; }
  const opens = (url, protocols) => new Promise((resolve) => {
    const s = new WebSocket(url, protocols);
    s.onopen = () => { s.close(); resolve("opened"); };
    s.onerror = () => resolve("refused");
  });
  out.ws = await opens(ws + "/ws");
  out.viser_ws = await opens(ws + "/viser", [PROTOCOL]);
  return out;
}
"""


class _AttackerPage(BaseHTTPRequestHandler):
    """Serves a blank page and, at /frame, one that frames the console."""

    target = ""

    def do_GET(self) -> None:
        if self.path.startswith("/frame"):
            body = f'<iframe id="f" src="{self.target}/" width="400" height="300"></iframe>'
        else:
            body = "<title>attacker</title><p>nothing to see</p>"
        data = body.encode()
        self.send_response(200)
        self.send_header("content-type", "text/html")
        self.send_header("content-length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def log_message(self, *args: Any) -> None:  # keep the test output clean
        pass


@pytest.fixture(scope="module")
def attacker(live: str) -> Iterator[int]:
    _AttackerPage.target = live
    server = ThreadingHTTPServer(("127.0.0.1", 0), _AttackerPage)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server.server_address[1]
    server.shutdown()
    server.server_close()
    thread.join(timeout=10)


@pytest.fixture(scope="module")
def rebinding_browser(playwright_driver: Any) -> Iterator[Any]:
    args = [*CHROMIUM_ARGS, f"--host-resolver-rules=MAP {REBIND} 127.0.0.1"]
    b = playwright_driver.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=args)
    yield b
    b.close()


@pytest.mark.parametrize("attacker_host", ["127.0.0.1", REBIND])  # same-site, cross-site
def test_a_page_on_another_origin_can_do_nothing(
    rebinding_browser: Any, live: str, attacker: int, attacker_host: str
) -> None:
    c = open_console(rebinding_browser, live)  # the stage at a known, reachable pose
    before = c.state()
    runs_before = c.api("GET", "/api/runs").json()
    page = c.page.context.new_page()
    page.goto(f"http://{attacker_host}:{attacker}/")
    script = ATTACKS_JS.replace("PROTOCOL", json.dumps(f"viser-v{viser.__version__}"))
    seen = page.evaluate(script, live)
    assert seen["read_state"] == "blocked"  # same-origin policy: no CORS header is sent
    assert seen["loop"] == "blocked"  # the preflight is refused
    assert seen["ws"] == "refused"
    assert seen["viser_ws"] == "refused"
    after = c.wait_for(lambda s: s["t_s"] > before["t_s"] + 0.2)
    assert after["halted"] is False
    assert after["setpoint"] == before["setpoint"]
    assert after["loop"] == before["loop"]
    assert c.api("GET", "/api/runs").json() == runs_before
    page.close()
    c.page.context.close()


def test_another_site_cannot_frame_the_console(
    rebinding_browser: Any, live: str, attacker: int
) -> None:
    context = rebinding_browser.new_context(viewport=VIEWPORT)
    page = context.new_page()
    page.goto(f"http://{REBIND}:{attacker}/frame")
    expect(page.locator("#f")).to_be_attached()
    deadline = time.monotonic() + 15.0
    while not any(f.url.startswith("chrome-error:") for f in page.frames[1:]):
        assert time.monotonic() < deadline, [f.url for f in page.frames]
        page.wait_for_timeout(100)
    context.close()


def test_a_rebinding_name_gets_nothing_from_the_console(rebinding_browser: Any, live: str) -> None:
    """``evil.test`` now resolves to the console's address: the page it serves would be
    same-origin with the console, so the Host header is the only thing left to refuse."""
    port = live.rsplit(":", 1)[1]
    context = rebinding_browser.new_context(viewport=VIEWPORT)
    page = context.new_page()
    response = page.goto(f"http://{REBIND}:{port}/")
    assert response is not None
    assert response.status == 403
    state = page.goto(f"http://{REBIND}:{port}/api/state")
    assert state is not None
    assert state.status == 403
    context.close()


def test_the_consoles_own_page_still_works(rebinding_browser: Any, live: str) -> None:
    c = open_console(rebinding_browser, live)
    switch = c.page.get_by_role("switch", name="End-effector closed loop")
    switch.click()
    expect(switch).to_have_attribute("aria-checked", "true")
    c.wait_for(lambda s: s["loop"] == "closed")
    c.page.get_by_role("button", name="HALT").click()
    c.wait_for(lambda s: s["halted"])
    assert c.errors == []
    c.page.context.close()
