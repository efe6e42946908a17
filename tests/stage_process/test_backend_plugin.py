"""A backend is a plug-in: one registered from outside the console is chosen by name, takes
its own options and carries moves, with no edit anywhere else."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.common.settings import Settings
from server.in_process import create_app
from server.stage_process.backends import registry
from tests.stage_process import ideal_backend


@pytest.fixture
def ideal() -> Iterator[None]:
    registry.register(ideal_backend)
    try:
        yield
    finally:
        registry.unregister(ideal_backend.NAME)


def test_a_registered_backend_is_chosen_by_name_and_moves(ideal: None, tmp_path: Path) -> None:
    assert "ideal" in registry.names()
    settings = Settings(stage="ideal", clock="virtual", data_dir=tmp_path, view3d=False,
                        stage_options={"offset_um": 0.0})  # fmt: skip
    with TestClient(create_app(settings)) as client:
        health = client.get("/api/health").json()
        assert (health["stage"], health["identity"]) == ("ideal", "ideal stage 1.0")
        pose = {"x_um": 2.0, "y_um": -1.0, "gamma_urad": -300.0}
        reply = client.post("/api/move", json={**pose, "wait": True, "timeout_s": 5})
        assert reply.status_code == 200, reply.text
        measured = reply.json()["state"]["measured"]
        for axis, value in pose.items():  # exact probes, instant PZTs: on the pose itself
            assert measured[axis] == pytest.approx(value, abs=1e-6)
        stage = client.app.state.stage_service.console.stage  # type: ignore[attr-defined]
        assert stage.exchanges > 0


def test_its_options_are_its_own(ideal: None) -> None:
    import argparse

    parser = argparse.ArgumentParser()
    registry.add_arguments(parser)
    args = parser.parse_args(["--stage", "ideal", "--ideal-offset-um", "0.5"])
    assert registry.options_from_args(args, "ideal") == {"offset_um": 0.5}
    assert "MICROSTAGE_IDEAL_OFFSET_UM" in registry.known_variables()
    options = registry.options(Settings(stage="ideal", stage_options={"offset_um": 0.5}))
    assert options.offset_um == 0.5  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="--ideal-offset-um"):
        registry.options(Settings(stage="ideal", stage_options={"offset_um": "far"}))


def test_an_unknown_backend_is_named_with_the_ones_there_are() -> None:
    with pytest.raises(ValueError, match=r"unknown stage 'nowhere'; available: .*gcs.*sim"):
        registry.get("nowhere")
