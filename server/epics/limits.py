"""A motor record's soft limits and speeds, from the workspace and the controller.

The workspace couples the three axes: it is the PZTs' stroke box mapped through the
Jacobian (eq. 3, pose = J Δl), so how far X may go depends on where Y and γ stand. A
record's HLM/LLM (and DHLM/DLLM, the same: no offset, no direction flip) are the reach along
its own axis from the commanded setpoint with the other two held, as ``GET /api/reach``
computes it: along pose axis k the extensions move as Δl(t) = Δl(p) + t·J⁻¹e_k, and each
PZT's stroke bounds t on one side. They change whenever another axis moves.

A piezo move is not a velocity profile the operator sets: the controller shapes every move
as a rest-to-rest quintic whose fastest PZT stays under its velocity limit. Along pose
axis k the PZTs move at |J⁻¹e_k| times the pose speed, so the pose speed the limit allows
is that limit over max_i |J⁻¹[i, k]|: VELO from the controller's limit, VMAX from the
amplifier's slew (``sim.scan.limits``).
"""

from __future__ import annotations

import numpy as np

from sim.linear import LinearKinematics
from sim.types import Pose
from sim.workspace import StrokeRange

_FLAT = 1e-12  # a Jacobian entry this small does not move that PZT along the axis
_AT_LIMIT = 1e-9  # as sim.workspace.check: a pose at its limit is reachable


def axis_reach(
    kin: LinearKinematics, stroke: StrokeRange, pose: Pose, axis: int
) -> tuple[float, float] | None:
    """Lowest and highest reachable value of pose coordinate ``axis``, the others held (eq. 3).

    Parameters
    ----------
    kin : LinearKinematics
        The Jacobian in force.
    stroke : StrokeRange
        Every PZT's extension range, µm.
    pose : Pose
        Where the other two axes stand (x µm, y µm, γ µrad).
    axis : int
        0 for x (µm), 1 for y (µm), 2 for γ (µrad).

    Returns
    -------
    tuple of float or None
        (low, high) in the axis' unit; None when ``pose`` itself is outside the stroke.
    """
    if axis not in (0, 1, 2):
        raise ValueError(f"axis must be 0, 1 or 2, got {axis!r}")
    l_um = kin.inverse(np.asarray(pose, dtype=np.float64))
    rate = kin.inverse_jacobian[:, axis]  # dΔl / d(pose_k): µm per µm or per µrad
    lo, hi = -np.inf, np.inf
    for i in range(3):
        if abs(rate[i]) < _FLAT:
            continue
        t_min = (stroke.min_um - l_um[i]) / rate[i]
        t_max = (stroke.max_um - l_um[i]) / rate[i]
        lo = max(lo, min(t_min, t_max))
        hi = min(hi, max(t_min, t_max))
    if not (lo <= _AT_LIMIT and hi >= -_AT_LIMIT):
        return None
    base = float(pose[axis])
    return base + float(lo), base + float(hi)


def axis_speed(kin: LinearKinematics, axis: int, pzt_speed_um_s: float) -> float:
    """The pose speed along ``axis`` (µm/s or µrad/s) at which the fastest PZT moves at
    ``pzt_speed_um_s``: that speed over max_i |J⁻¹[i, axis]| (eq. 3 differentiated)."""
    if axis not in (0, 1, 2):
        raise ValueError(f"axis must be 0, 1 or 2, got {axis!r}")
    if not (np.isfinite(pzt_speed_um_s) and pzt_speed_um_s > 0):
        raise ValueError(f"pzt_speed_um_s must be finite and > 0, got {pzt_speed_um_s!r}")
    return float(pzt_speed_um_s / np.max(np.abs(kin.inverse_jacobian[:, axis])))


def pzt_speed(kin: LinearKinematics, axis: int, axis_speed_per_s: float) -> float:
    """Inverse of ``axis_speed``: the fastest PZT's speed (µm/s) for a pose speed along
    ``axis`` (µm/s or µrad/s)."""
    if not (np.isfinite(axis_speed_per_s) and axis_speed_per_s > 0):
        raise ValueError(f"the speed must be finite and > 0, got {axis_speed_per_s!r}")
    return float(axis_speed_per_s * np.max(np.abs(kin.inverse_jacobian[:, axis])))
