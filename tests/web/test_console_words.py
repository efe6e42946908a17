"""Words for operators: every text the server can send with a route or an exception name in
it is said by the page without them (web/js/words.js), and the time has one format."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from browser_console import Console
from playwright.sync_api import expect

pytestmark = [pytest.mark.browser, pytest.mark.without_3d_view]

ROOT = Path(__file__).resolve().parents[2]
# The server's refusals and acknowledgements, as its source writes them.
SOURCES = ["server/stage_process/gate.py", "server/stage_process/loop.py",
           "server/web_process/api/motion.py", "server/web_process/api/control.py"]  # fmt: skip
_STRING = re.compile(r'f?"([^"\n]*(?:/api/|Error)[^"\n]*)"')


def _server_texts() -> list[str]:
    texts: list[str] = []
    for rel in SOURCES:
        for line in (ROOT / rel).read_text().splitlines():
            if line.lstrip().startswith(("#", "from ", "import ", "@router")):
                continue
            for m in _STRING.finditer(line):
                texts.append(re.sub(r"\{[^}]*\}", "alice", m.group(1)))  # fill the f-string
    return texts


def test_the_server_texts_are_said_without_routes(console: Console) -> None:
    texts = [t for t in _server_texts() if "/api/" in t and " " in t]  # sentences, not routes
    assert len(texts) >= 5, texts  # the gate's and the halt's texts at least
    said = console.page.evaluate(
        """async (texts) => {
        const w = await import("/js/words.js");
        return texts.map((t) => w.operatorText(t));
      }""",
        texts,
    )
    for before, after in zip(texts, said, strict=True):
        assert "/api/" not in after, (before, after)
        assert "POST" not in after, (before, after)
    assert "the stage is halted; press Reset to resume" in said


def test_exception_names_and_identities_are_worded(console: Console) -> None:
    cases = {
        "NotConnectedError: link to the controller lost: reset by peer":
            "the link to the controller was lost: reset by peer",
        "FaultError: the stage is held by run:4: only halt and cancel act until it ends":
            "the stage is held by run 4: only halt and cancel act until it ends",
        "script:10.0.0.5 is in control; claim with force to take it":
            "a script at 10.0.0.5 is in control; press Take control to take it",
    }  # fmt: skip
    said = console.page.evaluate(
        """async (texts) => {
        const w = await import("/js/words.js");
        return texts.map((t) => w.operatorText(t));
      }""",
        list(cases),
    )
    assert said == list(cases.values())
    times = console.page.evaluate(
        """async () => {
        const w = await import("/js/words.js");
        const now = new Date(2026, 11, 20, 15, 0, 0);
        return [w.fmtTime(new Date(2026, 11, 20, 9, 5, 7).getTime() / 1000, now),
                w.fmtTime(new Date(2026, 11, 19, 23, 59, 59).getTime() / 1000, now)];
      }"""
    )
    assert times == ["09:05:07", "2026-12-19 23:59:59"]
    expect(console.page.get_by_role("status", name="Connection")).to_have_text("connected")
