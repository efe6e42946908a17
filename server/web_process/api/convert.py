"""From the loop's snapshot and the stage's reachability to the API's JSON shapes."""

from __future__ import annotations

from typing import Any

from server.common.snapshot import StateSnapshot
from server.web_process.api.schemas import CheckOut, PoseOut, StateOut, ViolationOut
from sim.types import Pose
from sim.workspace import Reachability, Violation


def pose_dict(p: Pose | None) -> dict[str, float] | None:
    return None if p is None else {"x_um": p[0], "y_um": p[1], "gamma_urad": p[2]}


def pose_out(p: Pose) -> PoseOut:
    return PoseOut(x_um=p[0], y_um=p[1], gamma_urad=p[2])


def state_dict(s: StateSnapshot) -> dict[str, Any]:
    """The snapshot as the ``/api/state`` document (and the websocket's ``state`` message)."""
    st = s.stats
    return {
        "t_s": s.t_s,
        "loop": s.mode,
        "setpoint": pose_dict(s.setpoint),
        "measured": pose_dict(s.measured),
        "true": pose_dict(s.true),
        "probe_um": None if s.probe_um is None else list(s.probe_um),
        "actuators": {
            "target_um": list(s.target_um),
            "measured_um": list(s.strain_um),
            "voltage_v": list(s.voltage_v),
            "true_um": None if s.true_l_um is None else list(s.true_l_um),
            "saturated": list(s.saturated),
            "servo_on": list(s.servo_on),
        },
        "on_target": s.on_target,
        "on_target_axes": dict(zip(("x", "y", "gamma"), s.on_target_axes, strict=True)),
        "moving": s.moving,
        "halted": s.halted,
        "fault": s.fault,
        "connected": s.connected,
        "move_id": s.move_id,
        "owner": s.owner,
        "tick": s.tick,
        "loop_stats": {
            "rate_hz": st.rate_hz,
            "clock": st.clock,
            "ticks": st.ticks,
            "overruns": st.overruns,
            "lateness_p50_ms": st.lateness_p50_ms,
            "lateness_p99_ms": st.lateness_p99_ms,
            "lateness_max_ms": st.lateness_max_ms,
            "tick_p50_ms": st.tick_p50_ms,
            "tick_p99_ms": st.tick_p99_ms,
            "window": st.window,
        },
    }


class StateEncoder:
    """JSON of the latest snapshot, encoded once per tick however many readers ask."""

    def __init__(self) -> None:
        self._last: tuple[StateSnapshot, bytes] | None = None

    def encode(self, snap: StateSnapshot) -> bytes:
        last = self._last  # one read: the pair is replaced whole, never mutated
        if last is not None and last[0] is snap:
            return last[1]
        body = StateOut.model_validate(state_dict(snap)).model_dump_json().encode()
        self._last = (snap, body)
        return body


def violation_out(v: Violation) -> ViolationOut:
    return ViolationOut(
        actuator=v.actuator, limit=v.limit, limit_um=v.limit_um, required_um=v.required_um
    )


def check_out(r: Reachability) -> CheckOut:
    limiting = r.limiting
    return CheckOut(
        reachable=r.reachable,
        pose=pose_out(r.pose),
        targets_um=list(r.l_um),
        limiting=None if limiting is None else violation_out(limiting),
        violations=[violation_out(v) for v in r.violations],
        message="reachable" if limiting is None else f"unreachable: {limiting.describe()}",
    )
