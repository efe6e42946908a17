"""What the stage process owns, assembled: the store writer, the event bus, the Stage
backend, the controller and its loop, and run sequencing.

``microstage serve`` runs this in its own process (``server.stage_process``); tests and
experiments may build it inside the web process on a virtual clock, through the same code.
"""

from __future__ import annotations

import logging
import os
import sys
import time

from server.events import EventBus
from server.loop import ControlLoop
from server.runs import RunManager
from server.settings import Settings
from server.stages import make_stage
from server.store import Store
from sim.controller import Controller, ControllerConfig
from sim.kinematics import StageKinematics

log = logging.getLogger(__name__)

# The loop thread must get the GIL back within a fraction of its 1 ms period; Python's
# default switch interval (5 ms) would let another thread of this process hold it far longer.
_SWITCH_INTERVAL_S = 0.0002


def build_loop(settings: Settings, bus: EventBus) -> ControlLoop:
    """The stage backend and the controller around it, joined by a control loop."""
    stage = make_stage(settings)
    config = ControllerConfig()  # the loop fits stroke and rate to the stage once connected
    return ControlLoop(
        stage,
        Controller(config),
        StageKinematics.from_jacobian(config.jacobian),
        bus,
        rate_hz=settings.loop_hz,
        clock=settings.clock,
        realtime=settings.realtime,
        start_halted=settings.start_halted,
        params_path=settings.data_dir / "controller.json",
        calibrations_dir=settings.data_dir / "calibrations",
    )


class StageService:
    """The stage side of the console, started and stopped as one."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.pid = os.getpid()
        self.started_s = time.time()
        self.store = Store(settings.data_dir)
        self.bus = EventBus(self.store)
        self.bus.start()
        try:
            self.loop = build_loop(settings, self.bus)
        except Exception:
            self.bus.stop()
            self.store.close()
            raise
        self.runs = RunManager(self.loop, self.store, self.bus)
        self._previous_switch_s = sys.getswitchinterval()

    def start(self) -> None:
        self._previous_switch_s = sys.getswitchinterval()
        if self.settings.clock == "wall":
            sys.setswitchinterval(_SWITCH_INTERVAL_S)
        self.loop.start()
        self.bus.publish(
            "server_start", "stage", stage=self.settings.stage, pid=self.pid,
            halted=self.settings.start_halted, loop_hz=self.loop.rate_hz,
        )  # fmt: skip

    def stop(self) -> None:
        """The run cancelled, the loop joined (the device keeps its targets), the log flushed."""
        self.runs.stop()
        self.loop.stop()
        self.bus.publish("server_stop", "stage", pid=self.pid)
        self.bus.stop()
        self.store.close()
        sys.setswitchinterval(self._previous_switch_s)

    def storage_status(self) -> dict[str, object]:
        """Whether the store's writes succeed (``GET /api/health``'s ``storage``)."""
        error = self.store.write_error
        return {"ok": error is None, "error": error, "lost_events": self.store.lost_events}

    def process_info(self) -> dict[str, float | int]:
        return {
            "pid": self.pid,
            "started_s": self.started_s,
            "uptime_s": time.time() - self.started_s,
            "ticks": self.loop.snapshot().tick,
        }
