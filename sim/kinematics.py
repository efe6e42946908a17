"""The one kinematics object everything above the Stage boundary reads.

It joins the constant Jacobian (eq. 5 by default, or an identified one) with the probe
geometry that turns the three raw eddy-current gaps into a pose. Control, reachability,
the workspace and the 3D view all read the same instance, and a calibration replaces the
whole object at once, so no reader ever sees a Jacobian from one calibration with a
probe transform from another.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sim import paper
from sim.linear import LinearKinematics
from sim.probes import ProbeGeometry, Triple
from sim.types import FloatArray, Pose


@dataclass(frozen=True)
class StageKinematics(LinearKinematics):
    """Eq. 3/5's constant-Jacobian maps plus the probe-to-pose transform (``sim.probes``)."""

    probes: ProbeGeometry = field(default_factory=ProbeGeometry)

    @classmethod
    def default(cls) -> StageKinematics:
        """Eq. 5 (the paper's experimental Jacobian) and the nominal probe geometry."""
        return cls(paper.JACOBIAN_EXPERIMENTAL.copy())

    @classmethod
    def from_jacobian(
        cls, jacobian: FloatArray, probes: ProbeGeometry | None = None
    ) -> StageKinematics:
        return cls(jacobian, probes if probes is not None else ProbeGeometry())

    def pose_from_probes(self, probe_um: Triple) -> Pose:
        """The end-effector pose the three raw gaps (µm) put it at."""
        return self.probes.pose_from_probes(probe_um)
