"""The layout of one tick's numbers as one float64 vector, and of the row it publishes.

``ControlLoop.step`` keeps a tick's numbers in one vector so that a tick builds no Python
objects: the stage's readings (``server.common.snapshot.RV_*``), two controller outputs
(each ``sim.control_law.O_*`` and its all-on-target flag: the one applied and the next),
the probes' pose, the setpoint, the held targets, the closed/halted/move-id of the row,
and a NaN and a zero to gather. The recorder's row is one gather of it (``ROW_FROM``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from server.common.columns import INDEX
from server.common.snapshot import (
    N_ROW,
    N_RV,
    ROW_SATURATED,
    ROW_SERVO,
    RV_PROBE,
    RV_SERVO,
    RV_STRAIN,
    RV_T_S,
    RV_TRUE,
    RV_TRUE_L,
    RV_VOLTAGE,
)
from sim import control_law as law

NAN3 = (math.nan, math.nan, math.nan)
OUT_N = law.N_OUT + 1
TV_OUT = (N_RV, N_RV + OUT_N)
TV_MEASURED = N_RV + 2 * OUT_N
TV_SETPOINT, TV_HOLD = TV_MEASURED + 3, TV_MEASURED + 6
TV_CLOSED, TV_HALTED, TV_MOVE = TV_HOLD + 3, TV_HOLD + 4, TV_HOLD + 5
TV_NAN, TV_ZERO = TV_HOLD + 6, TV_HOLD + 7
N_TV = TV_ZERO + 1


def row_from(out_at: int | None) -> NDArray[np.intp]:
    """Where each entry of a row comes from in the tick vector, with the output at out_at
    applied (None: none applied, so the reference is the setpoint, the targets the held
    ones, the estimate, correction and per-axis flags NaN, as the recorder keeps them then)."""
    idx = np.full(N_ROW, TV_NAN, dtype=np.intp)

    def put(column: str, at: int, n: int = 3) -> None:
        idx[INDEX[column] : INDEX[column] + n] = np.arange(at, at + n)

    idx[INDEX["t_s"]] = RV_T_S
    put("setpoint_x_um", TV_SETPOINT)
    put("measured_x_um", TV_MEASURED)
    put("true_x_um", RV_TRUE)
    put("strain_l1_um", RV_STRAIN)
    put("true_l1_um", RV_TRUE_L)
    put("voltage_l1_v", RV_VOLTAGE)
    put("probe1_um", RV_PROBE)
    put("closed_loop_bool", TV_CLOSED, 1)
    put("halted_bool", TV_HALTED, 1)
    put("move_id_int", TV_MOVE, 1)
    idx[ROW_SERVO : ROW_SERVO + 3] = np.arange(RV_SERVO, RV_SERVO + 3)  # as read, every tick
    if out_at is None:
        put("reference_x_um", TV_SETPOINT)
        put("target_l1_um", TV_HOLD)
        idx[INDEX["on_target_bool"]] = TV_ZERO
        idx[ROW_SATURATED : ROW_SATURATED + 3] = TV_ZERO
        return idx
    put("reference_x_um", out_at + law.O_REF)
    put("estimate_x_um", out_at + law.O_POSE)
    put("correction_x_um", out_at + law.O_CORR)
    put("target_l1_um", out_at + law.O_TARGETS)
    put("on_target_bool", out_at + law.N_OUT, 1)
    put("on_target_x_bool", out_at + law.O_ONT)
    idx[ROW_SATURATED : ROW_SATURATED + 3] = np.arange(out_at + law.O_SAT, out_at + law.O_SAT + 3)
    return idx


ROW_FROM = (row_from(TV_OUT[0]), row_from(TV_OUT[1]), row_from(None))
