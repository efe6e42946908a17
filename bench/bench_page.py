"""The page's responsiveness with the software-rendered 3D view, as figures.

Headless Debian Chromium (SwiftShader WebGL) on the console with the simulated stage: a
50 ms timer's gaps over 5 s and 8 scripted moves from their HTTP answer to the setpoint
shown in the page, with the 3D view at 30 Hz, at its default 10 Hz, and hidden. Written to
artifacts/responsiveness.json too. About 2 minutes. Run: ``python bench/bench_page.py``.
It drives the browser with the browser tests' own helpers (tests/web/browser_console.py).
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "web"))

from browser_console import (
    CHROMIUM,
    CHROMIUM_ARGS,
    SCREENSHOTS,
    Console,
    open_console,
    require_chromium,
)
from playwright.sync_api import expect, sync_playwright

from server.common.settings import Settings
from server.in_process import create_app
from server.web_process.testing import serve_in_thread

LAG_JS = """ms => new Promise(done => {
  const gaps = []; let last = performance.now();
  const id = setInterval(() => {
    const now = performance.now(); gaps.push(now - last); last = now;
  }, 50);
  setTimeout(() => { clearInterval(id); done(gaps); }, ms);
})"""


def _move_latency_s(c: Console, n: int) -> list[float]:
    """Wall time from a scripted move's answer to its setpoint shown in the page."""
    out = []
    for i in range(n):
        x = 0.5 + 0.25 * (i % 2)
        r = c.api("POST", "/api/move", x_um=x, y_um=0.0, gamma_urad=-380.0)
        t0 = time.monotonic()
        if r.status_code != 200:
            raise RuntimeError(f"move refused: {r.status_code} {r.text}")
        expect(c.page.locator("#sp-x")).to_have_text(f"{x:.3f}", timeout=60_000)
        out.append(time.monotonic() - t0)
    return out


def _figures(c: Console) -> dict[str, float]:
    gaps = sorted(c.page.evaluate(LAG_JS, 5000))
    lat = sorted(_move_latency_s(c, 8))
    return {
        "timer_gap_p50_ms": statistics.median(gaps),
        "timer_gap_p95_ms": gaps[int(0.95 * (len(gaps) - 1))],
        "timer_gap_max_ms": gaps[-1],
        "move_to_page_p50_s": statistics.median(lat),
        "move_to_page_max_s": lat[-1],
    }


def measure(browser: Any) -> dict[str, dict[str, float]]:
    app = create_app(Settings(data_dir=Path(tempfile.mkdtemp(prefix="microstage-bench-"))))
    with serve_in_thread(app) as url:
        c = open_console(browser, url)
        try:
            frame = c.page.frame_locator("#view3d")
            expect(frame.get_by_text("Connected", exact=True)).to_be_visible(timeout=30_000)
            c.page.wait_for_timeout(2000)  # past the first frames' shader compilation
            results = {}
            for rate_hz in (30.0, 10.0):
                for view in app.state.scene.views.values():
                    view.set_rate(rate_hz)
                results[f"view_{rate_hz:g}hz"] = _figures(c)
            c.page.get_by_role("button", name="Hide 3D view").click()
            c.page.wait_for_timeout(1000)
            results["view_hidden"] = _figures(c)
        finally:
            c.page.context.close()
    return results


def main() -> None:
    require_chromium()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True,
                                    args=CHROMIUM_ARGS)  # fmt: skip
        try:
            results = measure(browser)
        finally:
            browser.close()
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    (SCREENSHOTS.parent / "responsiveness.json").write_text(json.dumps(results, indent=2))
    print(f"{'3D view':12}{'timer gap p50/p95/max (ms)':>30}{'move -> page p50/max (s)':>28}")
    for name, r in results.items():
        gap_ms = (r["timer_gap_p50_ms"], r["timer_gap_p95_ms"], r["timer_gap_max_ms"])
        gaps = " / ".join(f"{v:.0f}" for v in gap_ms)
        moves = f"{r['move_to_page_p50_s']:.2f} / {r['move_to_page_max_s']:.2f}"
        print(f"{name:12}{gaps:>30}{moves:>28}")
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
