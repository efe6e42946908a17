"""Suite-wide settings. Under CI=true, hypothesis runs derandomized: a submission lands or
not on its own merits, never on the draw; locally it keeps exploring new examples (and its
database replays any failure it found)."""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("dev", print_blob=True)
settings.load_profile("ci" if os.environ.get("CI", "").lower() == "true" else "dev")

# The console's fixtures (an app on a virtual clock, a real uvicorn) for every room's tests.
pytest_plugins = ["tests.console_fixtures"]
