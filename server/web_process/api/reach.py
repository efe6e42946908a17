"""How far each axis can go from a pose with the other two held: the jog limits.

The workspace is the actuator box mapped through the Jacobian (eq. 3, pose = J Δl), so
along one pose axis the extensions move linearly, Δl(t) = Δl(p) + t·J⁻¹e_k, and each
PZT's stroke bounds t on one side or the other; the range is the intersection.
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
from fastapi import APIRouter, Query
from pydantic import BaseModel, Field

from server.common.run_specs import MAX_UM, MAX_URAD
from server.web_process.api.deps import StageDep
from server.web_process.api.schemas import PoseOut
from sim import paper
from sim.linear import LinearKinematics
from sim.types import Pose
from sim.workspace import StrokeRange

router = APIRouter(prefix="/api", tags=["state"])

AXES = ("x_um", "y_um", "gamma_urad")
_FLAT = 1e-12  # a Jacobian entry this small does not move that PZT along the axis


class AxisRangeOut(BaseModel):
    min: float = Field(description="lowest reachable value of this axis (µm or µrad)")
    max: float
    min_limit: str = Field(description="what stops the axis there, e.g. 'PZT2 max'")
    max_limit: str


class ReachOut(BaseModel):
    pose: PoseOut
    reachable: bool = Field(description="the pose itself is inside the workspace")
    x_um: AxisRangeOut | None = Field(description="None when the pose is unreachable")
    y_um: AxisRangeOut | None
    gamma_urad: AxisRangeOut | None
    stroke_um: list[float] = Field(description="(min, max) extension of every PZT")
    voltage_range_v: list[float] = Field(
        description="(min, max) amplifier output: the paper's amplifiers (section 4)"
    )


def axis_range(
    kin: LinearKinematics, stroke: StrokeRange, pose: Pose, axis: int
) -> AxisRangeOut | None:
    """Reachable interval of pose coordinate ``axis`` with the others fixed (eq. 3).

    Returns None when ``pose`` itself is outside the stroke on some PZT.
    """
    l_um = kin.inverse(np.asarray(pose, dtype=np.float64))
    rate = kin.inverse_jacobian[:, axis]  # dΔl / d(pose_k): µm per µm or per µrad
    lo, hi, lo_why, hi_why = -np.inf, np.inf, "", ""
    for i in range(3):
        if abs(rate[i]) < _FLAT:
            continue
        t_min = (stroke.min_um - l_um[i]) / rate[i]
        t_max = (stroke.max_um - l_um[i]) / rate[i]
        # Moving up the axis drives this PZT towards max when rate > 0, else towards min.
        up, down = (t_max, t_min) if rate[i] > 0 else (t_min, t_max)
        up_why = f"PZT{i + 1} {'max' if rate[i] > 0 else 'min'}"
        down_why = f"PZT{i + 1} {'min' if rate[i] > 0 else 'max'}"
        if up < hi:
            hi, hi_why = float(up), up_why
        if down > lo:
            lo, lo_why = float(down), down_why
    tol = 1e-9  # as sim.workspace.check: a pose at its limit is reachable
    if not (lo <= tol and hi >= -tol):
        return None
    base = float(pose[axis])
    return AxisRangeOut(min=base + lo, max=base + hi, min_limit=lo_why, max_limit=hi_why)


@router.get("/reach", response_model=ReachOut)
async def reach(
    stage: StageDep,
    x_um: Annotated[float | None, Query(ge=-MAX_UM, le=MAX_UM, allow_inf_nan=False)] = None,
    y_um: Annotated[float | None, Query(ge=-MAX_UM, le=MAX_UM, allow_inf_nan=False)] = None,
    gamma_urad: Annotated[
        float | None, Query(ge=-MAX_URAD, le=MAX_URAD, allow_inf_nan=False)
    ] = None,
) -> ReachOut:
    """Reachable range along x, y and γ from a pose (default: the current setpoint)."""
    sp = stage.snapshot().setpoint
    pose = Pose(
        sp.x_um if x_um is None else x_um,
        sp.y_um if y_um is None else y_um,
        sp.gamma_urad if gamma_urad is None else gamma_urad,
    )
    kin, stroke = stage.kinematics, stage.info.stroke
    ranges = [axis_range(kin, stroke, pose, k) for k in range(3)]
    ok = all(r is not None for r in ranges)
    return ReachOut(
        pose=PoseOut(x_um=pose[0], y_um=pose[1], gamma_urad=pose[2]),
        reachable=ok,
        x_um=ranges[0] if ok else None,
        y_um=ranges[1] if ok else None,
        gamma_urad=ranges[2] if ok else None,
        stroke_um=[stroke.min_um, stroke.max_um],
        # StageInfo carries no voltage range yet; every backend drives these amplifiers.
        voltage_range_v=list(paper.AMPLIFIER_VOLTAGE_RANGE_V),
    )
