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

from server.app import create_app
from server.settings import Settings

# The schema is read at collection, so the app exists at import; its lifespan (the loop,
# the store, the stream) runs around this module's tests only.
_DATA_DIR = Path(tempfile.mkdtemp(prefix="microstage-schemathesis-"))
APP = create_app(Settings(clock="virtual", data_dir=_DATA_DIR, view3d=False))
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)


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
    case.call_and_validate()
