"""Property-based API tests from /openapi.json: no server error and no response off its schema."""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from schemathesis.checks import CHECKS, load_all_checks

from server.common.settings import Settings
from server.in_process import create_app

# The schema is read at collection, so the app exists at import; its lifespan (the loop,
# the store, the stream) runs around this module's tests only.
_DATA_DIR = Path(tempfile.mkdtemp(prefix="microstage-schemathesis-"))
APP = create_app(Settings(clock="virtual", data_dir=_DATA_DIR, view3d=False))
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)
load_all_checks()
ALL_CHECKS = CHECKS.get_all()
# schemathesis.toml's one exception: a scan's path is judged whole, past what JSON Schema says.
JUDGED_WHOLE = {("POST", "/api/scans")}
BUT_ACCEPTANCE = [c for c in ALL_CHECKS if c.__name__ != "positive_data_acceptance"]
assert len(BUT_ACCEPTANCE) == len(ALL_CHECKS) - 1


@pytest.fixture(scope="module", autouse=True)
def running_app() -> Iterator[None]:
    with TestClient(APP):
        yield
    shutil.rmtree(_DATA_DIR, ignore_errors=True)


@schema.parametrize()
@settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
def test_api_conforms_to_its_schema(case: Any) -> None:
    judged_whole = (case.method.upper(), case.path) in JUDGED_WHOLE
    case.call_and_validate(checks=BUT_ACCEPTANCE if judged_whole else ALL_CHECKS)
