"""Requests that move the stage, decided at once in the caller's thread, applied by the loop.

Callers (the web process's operations, a run's thread, a CLI experiment) must learn
synchronously whether a move is refused, before the loop thread sees it: each request is
checked by the gate under its lock (connected, not faulted or halted, allowed to act, the
pose reachable), numbered and queued for the loop's next tick. The first request of an
operator while nobody holds control gives it control (``server.stage_process.control``).
"""

from __future__ import annotations

import math

from server.common.errors import FaultError, NotConnectedError
from server.stage_process.control import Control
from server.stage_process.gate import Move, Reset, SetMode, SetServo
from server.stage_process.loop import ControlLoop
from sim.controller import LoopMode
from sim.types import Pose

_AXIS_FIELD: dict[str, str] = {"x": "x_um", "y": "y_um", "gamma": "gamma_urad"}
_MODE_APPLIED_S = 0.1
_SERVO_SWITCHED_S = 2.0  # SVO and its SVO? over the controller's link, between two ticks


class Requests:
    """Motion requests to ``loop``; see the module docstring."""

    def __init__(self, loop: ControlLoop, control: Control) -> None:
        self._loop = loop
        self._control = control

    def move(self, pose: Pose, source: str) -> int:
        """Validate and queue an absolute move; returns its move id.

        Raises LimitError (unreachable: names the actuator and limit), FaultError (faulted,
        halted, or the stage is held by a run), ControlError (another operator is in
        control) or NotConnectedError, before anything moves.
        """
        loop, gate = self._loop, self._loop.gate
        with gate.lock:
            move_id = gate.admit(pose, loop.check(pose), source)
            took = gate.take_if_free(source)
            loop.enqueue(Move(pose, move_id))
        self._control.announce(took, None, source, forced=False)
        loop.bus.publish("move", source, move_id=move_id, **pose._asdict())
        return move_id

    def jog(self, axis: str, step: float, source: str) -> tuple[Pose, int]:
        """Move the commanded setpoint by ``step`` (µm for x, y; µrad for gamma)."""
        if not math.isfinite(step):
            raise ValueError("step must be finite")
        field = _AXIS_FIELD.get(axis)
        if field is None:
            raise ValueError(f"unknown axis {axis!r}; expected x, y or gamma")
        loop, gate = self._loop, self._loop.gate
        with gate.lock:
            base = gate.commanded
            pose = base._replace(**{field: getattr(base, field) + step})
            move_id = gate.admit(pose, loop.check(pose), source)
            took = gate.take_if_free(source)
            loop.enqueue(Move(pose, move_id))
        self._control.announce(took, None, source, forced=False)
        loop.bus.publish("jog", source, move_id=move_id, axis=axis, step=step, **pose._asdict())
        return pose, move_id

    def set_mode(self, mode: LoopMode, source: str) -> None:
        """Switch the end-effector loop (bumpless, in the controller); refused during a run
        (but the run's own) and for anyone but the operator in control."""
        if mode not in ("open", "closed"):
            raise ValueError(f"unknown loop mode {mode!r}")
        loop, gate = self._loop, self._loop.gate
        with gate.lock:
            gate.may_act(source)
            took = gate.take_if_free(source)
            loop.enqueue(SetMode(mode))
        self._control.announce(took, None, source, forced=False)
        loop.bus.publish("loop", source, mode=mode)
        if loop.running:  # answer once applied: a state read after the switch shows it
            loop.wait_until(lambda s: s.mode == mode or s.fault is not None, _MODE_APPLIED_S)

    def reset(self, source: str) -> None:
        """Clear a halt or fault; the setpoint becomes what the device holds. Refused
        during a run and for anyone but the operator in control."""
        loop, gate = self._loop, self._loop.gate
        snap = loop.snapshot()
        if not snap.connected:
            raise NotConnectedError("the stage is not connected; waiting for the link to return")
        off = [i + 1 for i, on in enumerate(snap.servo_on) if not on]
        # With its servo off a PZT follows a voltage, not the targets a move sends. A device
        # the console refuses was never switched on: its reset must learn it again first.
        if off and not loop.stage.info.refusal:
            raise FaultError(f"the servo of PZT {_names(off)} is off: switch it on before Reset")
        here = loop.pose_at(snap.target_um)  # what the device was last told to hold
        with gate.lock:  # admit moves at once; the tick re-reads the device's targets
            gate.may_act(source)
            took = gate.take_if_free(source)
            gate.clear(here)
            loop.enqueue(Reset())
        self._control.announce(took, None, source, forced=False)
        loop.bus.publish("reset", source)

    def set_servo(self, servo_on: dict[int, bool], source: str) -> tuple[bool, bool, bool]:
        """Switch the inner servo of PZTs (index 0-2) on or off, as SVO does: only while
        halted or faulted (the loop commands nothing then) and for the operator in control; the loop
        thread switches it between two ticks. The servo state per PZT once read back."""
        if not servo_on or any(i not in (0, 1, 2) for i in servo_on):
            raise ValueError(f"PZTs are 1, 2 and 3, got {sorted(i + 1 for i in servo_on)}")
        loop, gate = self._loop, self._loop.gate
        if not loop.snapshot().connected:
            raise NotConnectedError("the stage is not connected; waiting for the link to return")
        command = SetServo(tuple(sorted(servo_on.items())))
        with gate.lock:
            gate.may_act(source)
            if not (gate.halted or gate.fault is not None):
                raise FaultError("the servo is switched only while halted: press HALT first")
            took = gate.take_if_free(source)
            loop.enqueue(command)
        self._control.announce(took, None, source, forced=False)
        if not loop.wait_until(lambda _: command.done.done(), _SERVO_SWITCHED_S):
            raise NotConnectedError("the stage process did not switch the servo in time")
        command.done.result()  # the device's refusal, raised here
        wanted = {i: bool(v) for i, v in servo_on.items()}
        loop.wait_until(  # the next readings show it (SVO? is read back with them)
            lambda s: all(s.servo_on[i] == v for i, v in wanted.items()), _SERVO_SWITCHED_S
        )
        on = loop.snapshot().servo_on
        loop.bus.publish(
            "servo", source, servo_on={str(i + 1): v for i, v in sorted(wanted.items())}
        )
        return (on[0], on[1], on[2])

    def note_refusal(self, source: str, reason: str, pose: Pose) -> None:
        """Log a refusal decided outside the gate (a 3D click's dry run), for every page."""
        self._loop.bus.publish("refused", source, reason=reason, **pose._asdict())


def _names(pzts: list[int]) -> str:
    return " and ".join(str(n) for n in pzts)
