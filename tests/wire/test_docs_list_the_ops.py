"""docs/architecture.md lists the operations of ``server.wire.ops``: all of them, no others."""

from __future__ import annotations

import re
from pathlib import Path

from server.wire import ops

DOC = Path(__file__).resolve().parents[2] / "docs" / "architecture.md"


def test_the_architecture_page_lists_every_operation_and_no_other() -> None:
    text = DOC.read_text()
    block = text[text.index("<!-- ops:") : text.index("<!-- /ops -->")]
    listed = re.findall(r"^- `([a-z_]+)`: ", block, flags=re.M)
    assert listed == [op.name for op in ops.OPS]
    for op in ops.OPS:  # each with its own words
        assert f"- `{op.name}`: {op.doc}" in block
