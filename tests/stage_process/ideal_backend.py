"""A backend written outside the console, as a lab would write one: an ideal stage whose PZTs
reach their targets at once and whose probes read the eq. 5 pose exactly. Registered by a
test with ``server.stage_process.backends.registry.register``; nothing else is edited."""

from __future__ import annotations

from typing import Any

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from server.common.settings import Settings
from server.common.stage_info import StageInfo
from server.stage_process.backends import Readings
from server.stage_process.backends.registry import BackendOptions
from sim.kinematics import StageKinematics
from sim.types import Actuators
from sim.workspace import DEFAULT_STROKE

NAME = "ideal"
HELP = "an ideal stage for tests: instant PZTs, exact probes"


class Options(BackendOptions):
    model_config = SettingsConfigDict(env_prefix="MICROSTAGE_IDEAL_", frozen=True, extra="forbid")

    offset_um: float = Field(0.0, description="a constant added to every probe gap, µm")


class IdealStage:
    def __init__(self, offset_um: float) -> None:
        self.info = StageInfo(
            kind=NAME, stroke=DEFAULT_STROKE, servo_rate_hz=10_000.0, max_rate_hz=10_000.0,
            probe_channels=("a", "b", "c"), has_truth=False, identity="ideal stage 1.0",
        )  # fmt: skip
        self._kin = StageKinematics.default()
        self._targets = Actuators(0.0, 0.0, 0.0)
        self._t_s = 0.0
        self._offset_um = offset_um
        self.exchanges = 0

    def _read(self) -> Readings:
        pose = self._kin.pose_of(list(self._targets))
        gaps = self._kin.probes.probes_from_pose(pose)
        probe = (gaps[0] + self._offset_um, gaps[1] + self._offset_um, gaps[2] + self._offset_um)
        return Readings(self._t_s, tuple(self._targets), (0.0, 0.0, 0.0), probe)  # type: ignore[arg-type]

    def connect(self) -> Readings:
        return self._read()

    def close(self) -> None:
        pass

    def exchange(self, targets_um: Actuators | None, dt_s: float) -> Readings:
        if targets_um is not None:
            self._targets = targets_um
        self._t_s += dt_s
        self.exchanges += 1
        return self._read()

    def held_targets(self) -> Actuators:
        return self._targets

    def emergency_stop(self) -> None:
        pass

    def rearm(self) -> None:
        pass


def create(settings: Settings, options: Any) -> IdealStage:
    return IdealStage(options.offset_um)
