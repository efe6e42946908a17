"""Watching a controller between the console's own readings, without ticks of its own.

Every ``every``-th tick carries ``SVO?`` (and ``OVF?`` where the firmware answers it) after
its readings, in the same write, so the watch costs no round trip: EPICS motorPIGCS2 polls
both and flags a servo that dropped without an operator's action. A servo found off where
the console expects it on, or an overflow, is a fault with its reason; so is a probe input
that reads NaN, or the very same value ``frozen_ticks`` times running (a live eddy-current
reading never repeats exactly). No I/O here: the backend asks for the lines and hands back
the answers.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence

from server.gcs import controller as q

WATCH_HZ = 10.0  # how often SVO?/OVF? ride on a tick, as EPICS polls its status
FROZEN_TICKS = 500


class Watch:
    """The servo and overflow watch of one controller; see the module docstring."""

    def __init__(
        self,
        axes: Sequence[str],
        probe_channels: Sequence[str],
        overflow: bool = True,
        frozen_ticks: int = FROZEN_TICKS,
    ) -> None:
        self.axes = tuple(axes)
        self.probe_channels = tuple(probe_channels)
        self._q_svo = q.servo_state(self.axes)
        self._q_ovf = q.overflow(self.axes) if overflow else None
        self.every = 0  # ticks between looks; 0: not watching (while connecting)
        self.frozen_ticks = frozen_ticks
        self._lock = threading.Lock()
        self._expected = dict.fromkeys(self.axes, True)  # the servo state the operator set
        self.servo_on = dict.fromkeys(self.axes, True)  # as last read
        self._ticks = 0
        self._asked = 0  # answers this tick's lines get
        self._same = [0] * len(self.probe_channels)
        self._last_probe: tuple[float, ...] | None = None

    # ----- the operator's servo switch (any thread) -----
    def expect(self, servo_on: dict[str, bool]) -> None:
        """The servo state the console now expects: what it read, or what it switched."""
        with self._lock:
            self._expected.update(servo_on)
            self.servo_on.update(servo_on)

    def expected(self) -> dict[str, bool]:
        with self._lock:
            return dict(self._expected)

    # ----- a tick -----
    def lines(self) -> list[bytes]:
        """The watch's queries for this tick's write (none on most ticks)."""
        self._asked = 0
        if self.every <= 0:
            return []
        self._ticks += 1
        if self._ticks % self.every:
            return []
        lines = [self._q_svo.line] + ([self._q_ovf.line] if self._q_ovf is not None else [])
        self._asked = len(lines)
        return lines

    @property
    def n_answers(self) -> int:
        return self._asked

    def took(self, answers: list[list[str]]) -> str | None:
        """This tick's ``SVO?``/``OVF?`` answers: the fault they show, or None."""
        if not answers:
            return None
        servo = self._q_svo.parse(answers[0])
        with self._lock:
            self.servo_on.update(servo)
            dropped = [a for a in self.axes if self._expected[a] and not servo[a]]
        if dropped:
            names = ", ".join(dropped)
            return (
                f"the servo of axis {names} switched off without an operator's action "
                f"(SVO? {' '.join(f'{a}={int(servo[a])}' for a in self.axes)}): the axis is "
                "no longer held on its strain gauge; switch the servo on again, then reset"
            )
        if self._q_ovf is not None and len(answers) > 1:
            over = [a for a, v in self._q_ovf.parse(answers[1]).items() if v]
            if over:
                return (
                    f"overflow on axis {', '.join(over)} (OVF?): its sensor or amplifier is "
                    "out of range, so its position cannot be trusted"
                )
        return None

    def probe_fault(self, probe_um: Sequence[float]) -> str | None:
        """A probe input that reads NaN, or repeats itself ``frozen_ticks`` times: why."""
        for ch, v in zip(self.probe_channels, probe_um, strict=True):
            if not math.isfinite(v):
                return f"probe input {ch} reads {v!r}: the sensor or its cable failed"
        last, self._last_probe = self._last_probe, tuple(probe_um)
        for i, v in enumerate(probe_um):
            same = last is not None and v == last[i]
            self._same[i] = self._same[i] + 1 if same else 0
            if self._same[i] >= self.frozen_ticks:
                self._same[i] = 0
                return (
                    f"probe input {self.probe_channels[i]} frozen: the same reading "
                    f"({v:g} µm) {self.frozen_ticks} times in a row"
                )
        return None

    def restart(self) -> None:
        """Forget the probes' history (a new connection)."""
        self._same = [0] * len(self.probe_channels)
        self._last_probe = None
        self._ticks = 0
