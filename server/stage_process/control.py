"""Who may act: the operator in control, and a run holding the stage.

One operator is in control at a time (an identity of ``server.common.identity``); the
first to act while nobody holds control takes it, and taking it from another holder is an
explicit, logged act that every client hears about, the one who lost it included. A run
holds the stage for its own thread (``reserve_for``); halt is never asked. The state
itself is the gate's (``server.stage_process.gate.Gate``), decided under its lock.
"""

from __future__ import annotations

from server.common.errors import ControlError
from server.common.events import EventBus
from server.common.identity import holder_of
from server.stage_process.gate import RUN_PREFIX, Gate


class Control:
    """Control ownership over ``gate``, announced on ``bus``."""

    def __init__(self, gate: Gate, bus: EventBus) -> None:
        self._gate = gate
        self._bus = bus

    @property
    def holder(self) -> str | None:
        """The operator in control, None when free."""
        return self._gate.holder

    def claim(self, source: str, force: bool = False) -> str | None:
        """Take control for ``source``'s identity; returns the previous holder.

        Free or already ours: taken quietly. Held by another: ControlError unless
        ``force``, and then taken, logged as forced and announced to every client. A run
        in progress keeps the stage either way.
        """
        who = holder_of(source)
        if who.startswith(RUN_PREFIX):
            raise ValueError("a run cannot hold control")
        with self._gate.lock:
            previous = self._gate.holder
            if previous is not None and previous != who and not force:
                raise ControlError(f"{previous} is in control; claim with force to take it")
            self._gate.holder = who
        if previous != who:
            self.announce(who, previous, source, forced=previous is not None)
        return previous

    def release(self, source: str) -> bool:
        """Give control up; False (nothing changes) when ``source`` does not hold it."""
        who = holder_of(source)
        with self._gate.lock:
            if self._gate.holder != who:
                return False
            self._gate.holder = None
        self._bus.publish("control", source, holder=None, previous=who, forced=False)
        return True

    def reserve_for(self, owner: str, source: str) -> None:
        """Hold the stage for run ``owner``, started by ``source``, who must be in control
        (or take it, when free): one check, under the gate's lock."""
        with self._gate.lock:
            self._gate.may_act(source)
            took = self._gate.take_if_free(source)
            self._gate.reserve(owner)
        self.announce(took, None, source, forced=False)

    def end_reservation(self, owner: str) -> None:
        """The run ``owner`` has ended: the stage is free for the operator in control."""
        with self._gate.lock:
            if self._gate.owner == owner:
                self._gate.owner = None

    def announce(self, holder: str | None, previous: str | None, source: str, forced: bool) -> None:
        """Tell every client that control changed hands (nothing when it did not)."""
        if holder is not None:
            self._bus.publish("control", source, holder=holder, previous=previous, forced=forced)
