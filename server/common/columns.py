"""The columns of the console's servo-rate recorder, each named for its unit.

One row per tick of the control loop (``server.stage_process.recorder``); the web side
names them in ``GET /api/recorder?columns=`` and the snapshot's row layout follows them.
"""

from __future__ import annotations

_AXES = ("x_um", "y_um", "gamma_urad")
_PZT = ("l1", "l2", "l3")


def _pose_cols(prefix: str) -> tuple[str, ...]:
    return tuple(f"{prefix}_{a}" for a in _AXES)


COLUMNS: tuple[str, ...] = (
    "t_s",
    *_pose_cols("setpoint"),
    *_pose_cols("reference"),
    *_pose_cols("measured"),
    *_pose_cols("estimate"),
    *_pose_cols("true"),
    *_pose_cols("correction"),
    *(f"target_{p}_um" for p in _PZT),
    *(f"strain_{p}_um" for p in _PZT),
    *(f"true_{p}_um" for p in _PZT),
    *(f"voltage_{p}_v" for p in _PZT),
    *(f"probe{i}_um" for i in (1, 2, 3)),
    "closed_loop_bool",
    "on_target_bool",
    *(f"on_target_{a.split('_')[0]}_bool" for a in _AXES),
    "halted_bool",
    "move_id_int",
)
INDEX = {name: i for i, name in enumerate(COLUMNS)}
