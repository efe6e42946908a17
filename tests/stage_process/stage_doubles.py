"""Stages for tests: a wrapper around any backend that injects faults without touching the
loop's hot path (it offers no ``exchange_packed``, so the loop drives it through
``exchange``)."""

from __future__ import annotations

from dataclasses import replace

from server.common.errors import DeviceError, NotConnectedError
from server.common.stage_info import StageInfo
from server.stage_process.backends import Readings, Stage
from sim.types import Actuators


class Wrapped:
    """``inner`` as a Stage, every call handed on."""

    def __init__(self, inner: Stage) -> None:
        self.inner = inner

    @property
    def info(self) -> StageInfo:
        return self.inner.info

    def connect(self) -> Readings:
        return self.inner.connect()

    def close(self) -> None:
        self.inner.close()

    def exchange(self, targets_um: Actuators | None, dt_s: float) -> Readings:
        return self.inner.exchange(targets_um, dt_s)

    def held_targets(self) -> Actuators:
        return self.inner.held_targets()

    def emergency_stop(self) -> None:
        self.inner.emergency_stop()

    def rearm(self) -> None:
        self.inner.rearm()


class Flaky(Wrapped):
    """A failure on demand in the exchange (a broken cable, a bad reply); counts the stops."""

    def __init__(self, inner: Stage) -> None:
        super().__init__(inner)
        self.fail_with: Exception | None = None
        self.halts = 0

    def exchange(self, targets_um: Actuators | None, dt_s: float) -> Readings:
        if self.fail_with is not None:
            raise self.fail_with
        return super().exchange(targets_um, dt_s)

    def emergency_stop(self) -> None:
        self.halts += 1
        super().emergency_stop()


class Unplugged(Wrapped):
    """A device that is not there at start-up, and is plugged in later."""

    def __init__(self, inner: Stage) -> None:
        super().__init__(inner)
        self.plugged = False

    def connect(self) -> Readings:
        if not self.plugged:
            raise NotConnectedError("no answer from the controller")
        return super().connect()


class Erring(Wrapped):
    """A device that reports an error code with its readings (a GCS controller's ERR?)."""

    def __init__(self, inner: Stage) -> None:
        super().__init__(inner)
        self.error: DeviceError | None = None

    def exchange(self, targets_um: Actuators | None, dt_s: float) -> Readings:
        r = super().exchange(targets_um, dt_s)
        return r if self.error is None else replace(r, device_error=self.error)
