"""The one kinematics object everything above the Stage boundary reads.

It joins the constant Jacobian (eq. 5 by default, or an identified one) with the probe
geometry that turns the three raw eddy-current gaps into a pose. Control, reachability,
the workspace and the 3D view all read the same instance, and a calibration replaces the
whole object at once, so no reader ever sees a Jacobian from one calibration with a
probe transform from another.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from sim import paper
from sim.linear import LinearKinematics
from sim.models import LinearModel, QuadraticModel, model_from_dict
from sim.models import check as model_check
from sim.probes import ProbeGeometry, Triple
from sim.types import FloatArray, Pose
from sim.workspace import Reachability, StrokeRange


@dataclass(frozen=True)
class StageKinematics(LinearKinematics):
    """Eq. 3/5's constant-Jacobian maps plus the probe-to-pose transform (``sim.probes``).

    ``jacobian`` is the applied model's linear part (what the workspace polytopes read);
    ``model`` is the model itself, whose exact maps the feed-forward and reachability use
    (None: the constant J).
    """

    probes: ProbeGeometry = field(default_factory=ProbeGeometry)
    model: LinearModel | QuadraticModel | None = None

    @classmethod
    def default(cls) -> StageKinematics:
        """Eq. 5 (the paper's experimental Jacobian) and the nominal probe geometry."""
        return cls(paper.JACOBIAN_EXPERIMENTAL.copy())

    @classmethod
    def from_jacobian(
        cls, jacobian: FloatArray, probes: ProbeGeometry | None = None
    ) -> StageKinematics:
        return cls(jacobian, probes if probes is not None else ProbeGeometry())

    @classmethod
    def from_model(
        cls, model: LinearModel | QuadraticModel, probes: ProbeGeometry
    ) -> StageKinematics:
        """A calibration's kinematics: its linear part as J, the probe geometry kept."""
        linear = model.jacobian if isinstance(model, LinearModel) else model.linear
        return cls(np.array(linear), probes, model)

    @property
    def exact(self) -> LinearModel | QuadraticModel:
        """The applied model (the constant J when none was applied)."""
        return self.model if self.model is not None else LinearModel(self.jacobian)

    def pose_of(self, l_um: ArrayLike) -> Pose:
        """The pose the model puts at extensions l (µm): F(l), eq. 3 for the linear one."""
        v = self.exact.forward(np.asarray(l_um, dtype=np.float64))
        return Pose(float(v[0]), float(v[1]), float(v[2]))

    def check(self, stroke: StrokeRange, pose: Pose) -> Reachability:
        """Reachability through the model's exact inverse (``sim.models.check``)."""
        return model_check(self.exact, stroke, pose)

    def model_dict(self) -> dict[str, Any]:
        """The applied model's JSON form (``sim.models``)."""
        return self.exact.to_dict()

    @classmethod
    def from_model_dict(cls, d: Any, probes: ProbeGeometry) -> StageKinematics:
        return cls.from_model(model_from_dict(d), probes)

    def pose_from_probes(self, probe_um: Triple) -> Pose:
        """The end-effector pose the three raw gaps (µm) put it at."""
        return self.probes.pose_from_probes(probe_um)

    def pose_into(self, v: FloatArray, gaps_at: int, pose_at: int) -> None:
        """``pose_from_probes`` on one vector: the gaps at v[gaps_at:+3], the pose written
        to v[pose_at:+3] (``ProbeGeometry.pose_into``: the server's per-tick path)."""
        self.probes.pose_into(v, gaps_at, pose_at)
