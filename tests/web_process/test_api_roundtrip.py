"""Round trips through JSON (hypothesis): check agrees with the workspace, moves keep their pose."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from server.common.settings import Settings
from server.in_process import create_app
from server.stage_process.console import StageConsole
from sim.types import Pose
from sim.workspace import check as workspace_check

um = st.floats(-20.0, 20.0, allow_nan=False)
urad = st.floats(-900.0, 100.0, allow_nan=False)
stroke_um = st.floats(0.0, 10.0, allow_nan=False)
SETTINGS = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


@pytest.fixture(scope="module")
def api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    data_dir: Path = tmp_path_factory.mktemp("roundtrip")
    app = create_app(Settings(clock="virtual", data_dir=data_dir, view3d=False))
    with TestClient(app) as client:
        yield client


def _loop(api: TestClient) -> StageConsole:
    loop: StageConsole = api.app.state.stage_service.console  # type: ignore[attr-defined]
    return loop


@SETTINGS
@given(x=um, y=um, g=urad)
def test_check_agrees_with_the_workspace(api: TestClient, x: float, y: float, g: float) -> None:
    loop = _loop(api)
    body = api.post("/api/check", json={"x_um": x, "y_um": y, "gamma_urad": g}).json()
    expected = workspace_check(loop.kinematics, loop.stage.info.stroke, Pose(x, y, g))
    assert body["reachable"] is expected.reachable
    assert_allclose(body["targets_um"], expected.l_um, rtol=1e-12, atol=1e-12)
    assert len(body["violations"]) == len(expected.violations)


@SETTINGS
@given(l1=stroke_um, l2=stroke_um, l3=stroke_um)
def test_a_reachable_move_keeps_its_pose_exactly(
    api: TestClient, l1: float, l2: float, l3: float
) -> None:
    loop = _loop(api)
    x, y, g = (float(v) for v in loop.kinematics.forward([l1, l2, l3]))
    # The forward map's rounding may leave the box by 1e-15 µm at its faces.
    assume(workspace_check(loop.kinematics, loop.stage.info.stroke, Pose(x, y, g)).reachable)
    r = api.post("/api/move", json={"x_um": x, "y_um": y, "gamma_urad": g})
    assert r.status_code == 200, r.text
    assert r.json()["setpoint"] == {"x_um": x, "y_um": y, "gamma_urad": g}  # JSON keeps floats
    assert loop.step().setpoint == (x, y, g)
