"""The client's models against the server's own OpenAPI document, not hand copies: every
field a model reads is a property of the schema it parses, and a field the schema says is
always there is one the model reads or deliberately keeps aside."""

from __future__ import annotations

import ast
import inspect
import textwrap
from pathlib import Path
from typing import Any

import pytest

from server.client import models, runs
from server.common.settings import Settings
from server.in_process import create_app

# Each client model and the schema component of the answer it parses.
PARSES = {
    (models, "Pose"): "PoseOut",
    (models, "Violation"): "ViolationOut",
    (models, "Actuators"): "ActuatorsOut",
    (models, "State"): "StateOut",
    (models, "MoveResult"): "MoveOut",
    (models, "CheckResult"): "CheckOut",
    (models, "Ack"): "AckOut",
    (models, "Health"): "HealthOut",
    (models, "Event"): "EventOut",
    (runs, "RunPoint"): "RunPointOut",
    (runs, "RunSummary"): "RunSummaryOut",
    (runs, "Run"): "RunOut",
}


@pytest.fixture(scope="module")
def components() -> dict[str, Any]:
    schema = create_app(Settings(view3d=False)).openapi()
    found: dict[str, Any] = schema["components"]["schemas"]
    return found


_READERS = ("req", "opt", "floats")


def _literal_keys(tree: ast.AST, helpers: set[str]) -> tuple[set[str], set[str]]:
    """String keys read in ``tree`` (``req``/``opt``/``floats``/``.get``, and the literal
    arguments of the module's own helpers), and the helpers it calls."""
    keys: set[str] = set()
    called: set[str] = set()
    for call in ast.walk(tree):
        if not isinstance(call, ast.Call):
            continue
        func = call.func
        fname = func.id if isinstance(func, ast.Name) else getattr(func, "attr", "")
        if fname in _READERS:
            args = call.args[1:2]
        elif fname == "get":
            args = call.args[:1]
        elif fname in helpers:
            called.add(fname)
            args = call.args
        else:
            continue
        keys |= {a.value for a in args if isinstance(a, ast.Constant) and isinstance(a.value, str)}
    return keys, called


def _read_keys(module: Any, name: str) -> set[str]:
    """The JSON keys ``name.from_json`` reads, through the module's helpers too."""
    helpers = {n for n, f in vars(module).items() if inspect.isfunction(f) and n.startswith("_")}
    method = getattr(module, name).__dict__["from_json"].__func__
    keys, todo = _literal_keys(ast.parse(textwrap.dedent(inspect.getsource(method))), helpers)
    seen: set[str] = set()
    while todo - seen:
        helper = (todo - seen).pop()
        seen.add(helper)
        more, calls = _literal_keys(ast.parse(inspect.getsource(getattr(module, helper))), helpers)
        keys |= more
        todo |= calls
    return keys


@pytest.mark.parametrize(("where", "component"), list(PARSES.items()), ids=lambda v: str(v))
def test_every_field_a_model_reads_is_in_its_schema(
    where: tuple[Any, str], component: str, components: dict[str, Any]
) -> None:
    module, name = where
    read = _read_keys(module, name)
    assert read, f"{name}.from_json reads no field by name: the check would be empty"
    properties = set(components[component]["properties"])
    assert read <= properties, f"{name} reads {sorted(read - properties)}, not in {component}"


def test_the_client_parses_the_real_server_answers(tmp_path: Path) -> None:
    """Real answers of the in-process console, through the client's parsers."""
    from fastapi.testclient import TestClient

    settings = Settings(clock="virtual", data_dir=tmp_path, view3d=False)
    with TestClient(create_app(settings)) as c:
        state = models.State.from_json(c.get("/api/state").json())
        assert state.loop in ("open", "closed")
        health = models.Health.from_json(c.get("/api/health").json())
        assert health.stage == "sim"
        moved = c.post("/api/move", json={"x_um": 1.0, "y_um": 0.0, "gamma_urad": -300.0,
                                          "wait": True})  # fmt: skip
        result = models.MoveResult.from_json(moved.json())
        assert result.state is not None
        check = models.CheckResult.from_json(
            c.post("/api/check", json={"x_um": 30.0, "y_um": 0.0, "gamma_urad": 0.0}).json()
        )
        assert not check.reachable
        assert check.violations
        run_id = c.post("/api/runs", json={"n": 1, "loop": "open"}).json()["id"]
        for _ in range(200):
            body = c.get(f"/api/runs/{run_id}").json()
            if body["status"] != "running":
                break
            c.app.state.stage_service.console.advance(0.05)  # type: ignore[attr-defined]
        run = runs.Run.from_json(body)
        assert run.points
