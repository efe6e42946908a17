"""A path streamed into the control loop: a sample per tick from preallocated arrays.

``StreamFeed`` holds the trajectory as one (n, 9) array (position, velocity, acceleration:
the layout of the law's stream slots ``S_SPOS`` … ``S_SACC``); a tick copies one row of it
into the controller's state, and nothing is built. What the loop saw along the path is in
its recorder's rows, which ``samples_seen`` maps back to the samples afterwards.

A late tick (an overrun) covers several periods, and its targets hold for all of them:
it streams the sample at their middle, and the next tick the one due at the stage's time,
so the path keeps its clock; the samples passed over stay NaN and are counted
(``skipped``). The loop's commands for a scan (``StartStream``, ``EndStream``,
``Passive``) are applied by its thread at the start of a tick, like every other command.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import numpy as np

from server.common.columns import INDEX
from server.common.snapshot import RV_T_S
from sim import control_law as law
from sim.controller import Controller
from sim.scan import Trajectory
from sim.types import FloatArray, Pose

_SLOTS = slice(law.S_SPOS, law.S_SACC + 3)  # r, ṙ, r̈: nine consecutive slots
Triple = tuple[float, float, float]


class StreamFeed:
    """One streamed path and what the loop saw of it; the loop thread drives it."""

    def __init__(
        self,
        trajectory: Trajectory,
        lag_s: Triple = (0.0, 0.0, 0.0),
        lag2_s2: Triple = (0.0, 0.0, 0.0),
        correction_per_s: float | None = None,
        reference: FloatArray | None = None,
    ) -> None:
        """``reference`` (n, 3): the positions streamed, when not the path's own."""
        position = trajectory.position if reference is None else reference
        self.samples = np.ascontiguousarray(
            np.hstack([position, trajectory.velocity, trajectory.acceleration])
        )
        self.n = len(self.samples)
        self.period_s = 1.0 / trajectory.rate_hz
        self.lag_s, self.lag2_s2 = lag_s, lag2_s2
        self.correction_per_s = correction_per_s
        self.k = 0  # the next sample
        self.skipped = 0
        self.status = "waiting"  # streaming, then completed, stopped, halted, faulted, failed
        self.reason: str | None = None
        self.t0_s = math.nan  # the stage's time at sample 0's update
        self._done = threading.Event()

    @property
    def finished(self) -> bool:
        return self._done.is_set()

    def wait(self, timeout_s: float) -> bool:
        return self._done.wait(timeout_s)

    # ----- the loop thread -----
    def begin(self, controller: Controller) -> None:
        """Start the controller's stream from its reference (at rest there)."""
        try:
            controller.start_stream(
                controller.reference, self.lag_s, self.lag2_s2, self.correction_per_s
            )
        except ValueError as exc:
            self.finish("failed", f"the stream could not start: {exc}")
            return
        self.status = "streaming"

    def put(self, state: law.MutableVector, tv: FloatArray, dt_s: float) -> bool:
        """Sample k (for a late tick of dt_s, the one in the middle of its periods) into the
        law's stream slots; False when the controller's stream was ended by something
        else (a new setpoint)."""
        if not state[law.S_STREAM] > 0.5:
            self.finish("stopped", "the controller's stream was ended by a change of setpoint")
            return False
        k = self.k
        if k == 0:  # the readings' time sample 0 is judged at: the recorder's rows from here
            self.t0_s = float(tv[RV_T_S])
        if dt_s > 1.5 * self.period_s:
            k = min(self.n - 1, k + (round(dt_s / self.period_s) - 1) // 2)
        if isinstance(state, np.ndarray):
            state[_SLOTS] = self.samples[k]
        else:  # the interpreted law's list (a process without the compiled law)
            state[_SLOTS] = self.samples[k].tolist()
        return True

    def took(self, dt_s: float) -> bool:
        """Sample k's update went out; True once the last sample has."""
        if dt_s > 1.5 * self.period_s:
            step = round(dt_s / self.period_s)
            self.skipped += min(step, self.n - self.k) - 1
            self.k += step
        else:
            self.k += 1
        return self.k >= self.n

    def finish(self, status: str, reason: str | None = None) -> None:
        if self._done.is_set():
            return
        self.status, self.reason = status, reason
        self._done.set()


_POSE = ("x_um", "y_um", "gamma_urad")
_MEASURED = [INDEX[f"measured_{a}"] for a in _POSE]
_TRUE = [INDEX[f"true_{a}"] for a in _POSE]
_TARGET = [INDEX[f"target_{p}_um"] for p in ("l1", "l2", "l3")]


def samples_seen(
    rows: FloatArray, t0_s: float, period_s: float, n: int, streamed: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per sample of the first ``streamed`` of ``n``, from the recorder's rows
    (``server.common.columns``): the probes' pose and the true pose read before its update,
    and the targets that update sent, (n, 3) each; NaN for a sample no tick streamed.
    Sample k's update read the readings of the row at t0 + k · period (the stage's clock)
    and sent the targets of the next row."""
    measured, true, targets = (np.full((n, 3), math.nan) for _ in range(3))
    if len(rows) < 2 or not math.isfinite(t0_s):
        return measured, true, targets
    at = (rows[:, 0] - t0_s) / period_s
    k = np.rint(at).astype(np.int64)
    ok = (k >= 0) & (k < min(n, streamed)) & (np.abs(at - k) < 0.25)
    ok[-1] = False  # its targets are in a row not taken yet
    rows_k, nxt = rows[ok], rows[np.nonzero(ok)[0] + 1]
    measured[k[ok]] = rows_k[:, _MEASURED]
    true[k[ok]] = rows_k[:, _TRUE]
    targets[k[ok]] = nxt[:, _TARGET]
    return measured, true, targets


@dataclass(frozen=True)
class StartStream:
    """Begin streaming ``feed`` at the next tick (refused, finished, while halted)."""

    feed: StreamFeed


@dataclass(frozen=True)
class EndStream:
    """End the stream where its reference is; the controller holds there."""

    reason: str


@dataclass(frozen=True)
class Passive:
    """``on``: command nothing, only read (the device plays a path of its own); off: take
    the position the device holds as the setpoint, as a reset does (no jump)."""

    on: bool
    applied: threading.Event = field(default_factory=threading.Event)


ScanCommand = StartStream | EndStream | Passive


class ScanTicks:
    """The control loop's part in a scan, applied by its thread (``ControlLoop`` has it)."""

    controller: Controller
    _feed: StreamFeed | None
    _passive: bool
    _active: bool
    _halted: bool
    _fault: str | None
    _connected: bool

    def _take_position(self) -> Pose:
        raise NotImplementedError

    def _apply_scan(self, cmd: ScanCommand) -> None:
        """A scan's command: a stream begun or ended, the loop passive or active again."""
        if isinstance(cmd, Passive):
            self._passive, self._active = cmd.on, False
            if not cmd.on and self._connected:
                self._take_position()
            cmd.applied.set()
        elif isinstance(cmd, EndStream):
            self._end_stream("stopped", cmd.reason)
        elif self._halted or self._fault or self._feed is not None:
            why = "a stream is in progress" if self._feed is not None else "halted or faulted"
            cmd.feed.finish("failed", f"the stream could not start: {why}")
        else:
            cmd.feed.begin(self.controller)
            self._feed = None if cmd.feed.finished else cmd.feed

    def _end_stream(self, status: str, reason: str | None = None, hold: bool = True) -> None:
        """The stream ends: the controller holds at its last reference (a halt leaves that
        to the reset, which starts the controller afresh where the device holds)."""
        feed, self._feed = self._feed, None
        if feed is None:
            return
        if hold and self.controller.streaming:
            self.controller.end_stream()
        feed.finish(status, reason)
