"""The request side of the control loop: the gate deciding at once, and the queued commands.

Callers (REST handlers, the 3D view, runs) must learn synchronously whether a move is
refused, before the loop thread sees it. The gate keeps the commanded setpoint (so jogs
queued back to back add up), the halt/fault/owner flags, and numbers the moves. All its
methods are called with ``lock`` held.

Two holds decide who may act (``may_act``); halt is never asked. A *run* holding the stage
(``owner``) leaves only its own thread acting: moves, jogs, loop switches and resets are
refused for everyone else, its starter included. The operator *in control* (``holder``,
an identity of ``server.common.identity``) is the only one whose motion, loop switch, reset or
run start is admitted; the first to act while nobody holds control takes it, and taking
it from another holder is an explicit, logged act (``ControlLoop.claim_control``).
"""

from __future__ import annotations

import threading
from concurrent.futures import Future
from dataclasses import dataclass, field

from server.common.errors import ControlError, FaultError, LimitError, NotConnectedError
from server.common.identity import holder_of
from sim.controller import LoopMode
from sim.types import Pose
from sim.workspace import Reachability

RUN_PREFIX = "run:"


class Gate:
    """Admission of motion requests; see the module docstring."""

    def __init__(self, commanded: Pose) -> None:
        self.lock = threading.Lock()
        self.commanded = commanded
        self.halted = False
        self.fault: str | None = None
        self.connected = True
        self.owner: str | None = None
        self.holder: str | None = None  # the operator in control (an identity)
        self._move_id = 0

    def admit(self, pose: Pose, reach: Reachability, source: str) -> int:
        """Number a move and make it the commanded setpoint, or raise why it is refused."""
        if not self.connected:
            raise NotConnectedError("the stage is not connected; POST /api/reset to reconnect")
        if self.fault is not None:
            raise FaultError(f"the stage is faulted ({self.fault}); POST /api/reset to clear")
        if self.halted:
            raise FaultError("the stage is halted; POST /api/reset to resume")
        self.may_act(source)
        limiting = reach.limiting
        if limiting is not None:
            raise LimitError(f"unreachable pose: {limiting.describe()}", reach.violations)
        self._move_id += 1
        self.commanded = pose
        return self._move_id

    def may_act(self, source: str) -> None:
        """Raise unless ``source`` may move, switch the loop or reset (halt never asks)."""
        if self.owner is not None:
            if source != self.owner:
                raise FaultError(
                    f"the stage is held by {self.owner}: only halt and cancel act until it ends"
                )
            return
        who = holder_of(source)
        if self.holder is not None and who != self.holder:
            raise ControlError(
                f"{self.holder} is in control; take control explicitly "
                "(POST /api/control/claim with force) to act"
            )

    def take_if_free(self, source: str) -> str | None:
        """Give control to ``source`` when nobody holds it; the new holder, or None."""
        who = holder_of(source)
        if self.holder is not None or who.startswith(RUN_PREFIX):
            return None
        self.holder = who
        return who

    def set_fault(self, message: str, connected: bool) -> None:
        with self.lock:
            self.fault = message
            self.connected = connected

    def clear(self, here: Pose) -> None:
        """After a reset: free to move again, from ``here``."""
        self.halted = False
        self.fault = None
        self.connected = True
        self.commanded = here

    def reserve(self, owner: str) -> None:
        if self.owner is not None and self.owner != owner:
            raise FaultError(f"the stage is held by {self.owner}")
        if self.fault is not None or self.halted:
            raise FaultError("the stage is halted or faulted; POST /api/reset first")
        self.owner = owner


# Commands queued for the loop thread, applied at the start of its next tick.


@dataclass(frozen=True)
class Move:
    """An admitted move: the loop applies it unless halted or faulted meanwhile."""

    pose: Pose
    move_id: int


@dataclass(frozen=True)
class SetMode:
    mode: LoopMode


@dataclass(frozen=True)
class Halt:
    """Stop where the stage is."""


@dataclass(frozen=True)
class Reset:
    """Clear halt and fault; the setpoint becomes what the device holds."""


@dataclass(frozen=True)
class SetServo:
    """Switch the inner servo of PZTs (index 0-2) on or off; applied between two ticks,
    only while halted. ``done`` gets None, or the refusal, from the loop thread."""

    servo_on: tuple[tuple[int, bool], ...]
    done: Future[None] = field(default_factory=Future, compare=False)


Command = Move | SetMode | Halt | Reset | SetServo
