"""An experiment on a live stage (``--stage gcs``) runs with what the console applied: the
active calibration and the saved tuning of its data directory, built by the stage
process's own builder."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from server.cli.stage_session import add_stage_arguments, live_session
from server.common.calibrations import CalibrationStore
from server.stage_process.session import LoopSession
from sim.kinematics import StageKinematics
from sim.models import LinearModel
from tests.gcs.fixtures import running_emulator

pytestmark = pytest.mark.slow


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_stage_arguments(parser)
    return parser.parse_args(argv)


def test_a_gcs_experiment_uses_the_applied_calibration_and_tuning(tmp_path: Path) -> None:
    # What a console left behind: a calibration applied (J scaled by 1.02) and a tolerance.
    jacobian = StageKinematics.default().jacobian * 1.02
    store = CalibrationStore(tmp_path / "calibrations")
    version = store.save(LinearModel(jacobian).to_dict(), "test", None)
    store.set_active(version)
    (tmp_path / "controller.json").write_text('{"tolerance_x_um": 0.037}')
    with running_emulator() as emu:
        args = _args("--stage", "gcs", "--gcs-address", f"127.0.0.1:{emu.port}",
                     "--data-dir", str(tmp_path))  # fmt: skip
        with live_session(args) as session:
            assert isinstance(session, LoopSession)
            assert session.tolerance[0] == pytest.approx(0.037)
            applied = np.asarray(session.kinematics.to_dict()["jacobian"])
            assert np.allclose(applied, jacobian)


def test_another_backends_flag_is_refused_for_the_simulator() -> None:
    from server.cli.stage_session import sessions

    with pytest.raises(ValueError, match="--gcs-address is an option of the gcs stage"):
        sessions(_args("--gcs-address", "127.0.0.1:1")).__enter__()
