"""Normal operation for the twin's tests: random moves over the workspace, the twin's batch
run every 50 ms of loop time (as its thread does at 20 Hz on the wall clock)."""

from __future__ import annotations

import numpy as np

from server.common.twin_status import TwinStatus
from server.stage_process.service import StageService
from server.stage_process.twin_watch import TwinWatch
from sim.twin import TwinAlarm

BATCH_S = 0.05


class Mover:
    """Random moves over the workspace (holds 0.05-0.5 s), the twin fed every batch."""

    def __init__(self, service: StageService, seed: int) -> None:
        self.service = service
        self.console = service.console
        twin = service.twin
        assert twin is not None
        self.twin: TwinWatch = twin
        self.rng = np.random.default_rng(seed)
        self.alarms: list[TwinAlarm] = []

    def hold(self, seconds: float) -> None:
        for _ in range(max(1, round(seconds / BATCH_S))):
            self.console.advance(BATCH_S)
            self.alarms += self.twin.poll()

    def moves(self, seconds: float) -> None:
        stroke = self.console.stage.info.stroke
        end = self.console.snapshot().t_s + seconds
        while self.console.snapshot().t_s < end:
            ext = self.rng.uniform(stroke.min_um + 0.5, stroke.max_um - 0.5, size=3)
            self.console.request_move(self.console.loop.pose_at(tuple(ext)), "test")
            self.hold(float(self.rng.uniform(0.05, 0.5)))

    def calibrated(self) -> TwinStatus:
        self.moves(self.twin.config.calibration_s)
        for _ in range(60):  # the window slides until it holds enough stretches at rest
            if self.twin.status().state == "monitoring":
                break
            self.moves(1.0)
        status = self.twin.status()
        assert status.state == "monitoring", status
        return status

    def until_alarm(self, limit_s: float, moving: bool = True) -> float:
        """Loop time from now to the first alarm the twin reports (moving or holding)."""
        t0 = self.console.snapshot().t_s
        first = len(self.alarms)
        while len(self.alarms) == first:
            elapsed = self.console.snapshot().t_s - t0
            assert elapsed < limit_s, f"no alarm within {limit_s} s: {self.twin.status().levels}"
            if moving:
                self.moves(BATCH_S)
            else:
                self.hold(BATCH_S)
        return self.console.snapshot().t_s - t0
