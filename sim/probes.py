"""The three eddy-current probes: raw gap readings (µm) from the pose, and the pose back.

Each probe faces a flat target fixed to the platform and reads the gap along its own axis.
Probe 1 faces x; probes 2 and 3 face y at ±``lever_mm`` either side of the centre, so their
sum gives y and their difference gives γ (the paper's three eddyNCDT 3700 probes; their
placement is not given, this is the usual one for an x-y-θ stage). The exact gap is the
ray-plane intersection of the probe axis with the rotated target plane; the pose comes
back by Newton from the linearised map, and ``ProbeErrors`` lets a simulated device read
with noise, scale and offset errors that the console's nominal ``ProbeGeometry`` does not
know about.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from sim.types import FloatArray, Pose

Triple = tuple[float, float, float]
_URAD = 1e-6
_UM_PER_MM = 1e3
_NEWTON_STEPS = 3  # each quasi-Newton step gains a factor ~γ (1e-3): nm -> 1e-12 µm


def _default_points_mm() -> tuple[tuple[float, float], ...]:
    return ((20.0, 0.0), (20.0, -15.0), (-20.0, -15.0))


def _default_normals() -> tuple[tuple[float, float], ...]:
    return ((1.0, 0.0), (0.0, 1.0), (0.0, 1.0))


@dataclass(frozen=True)
class ProbeGeometry:
    """Where the targets sit on the platform (mm, platform frame) and where each probe looks.

    ``normals`` are unit vectors from the probe towards its target: a reading grows as the
    target moves along it. ``gaps_um`` are the stand-offs at the rest pose.
    """

    points_mm: tuple[tuple[float, float], ...] = field(default_factory=_default_points_mm)
    normals: tuple[tuple[float, float], ...] = field(default_factory=_default_normals)
    gaps_um: Triple = (500.0, 500.0, 500.0)

    def __post_init__(self) -> None:
        if len(self.points_mm) != 3 or len(self.normals) != 3 or len(self.gaps_um) != 3:
            raise ValueError("a probe geometry has exactly three probes")
        arr = np.array([*self.points_mm, *self.normals, [*self.gaps_um[:2]], [self.gaps_um[2], 0]])
        if not np.all(np.isfinite(arr)):
            raise ValueError("probe geometry must be finite")
        for n in self.normals:
            if abs(math.hypot(*n) - 1.0) > 1e-9:
                raise ValueError(f"probe direction {n} is not a unit vector")
        if abs(np.linalg.det(self.linear_map())) < 1e-9:
            raise ValueError("these three probes cannot resolve x, y and γ")

    def linear_map(self) -> FloatArray:
        """∂gap/∂(x_um, y_um, γ_urad) at rest: gap ≈ g0 + n·t + γ n·(ẑ×p), small-angle motion."""
        rows = []
        for (px, py), (nx, ny) in zip(self.points_mm, self.normals, strict=True):
            rows.append([nx, ny, (ny * px - nx * py) * _UM_PER_MM * _URAD])
        return np.array(rows, dtype=np.float64)

    @cached_property
    def _inverse_map(self) -> FloatArray:
        inv: FloatArray = np.linalg.inv(self.linear_map()).astype(np.float64)
        return inv

    def probes_from_pose(self, pose: Pose) -> Triple:
        """Exact gaps (µm) at ``pose``: probe ray against the rotated, shifted target plane."""
        g = pose.gamma_urad * _URAD
        c, s = math.cos(g), math.sin(g)
        out = []
        for (px, py), (nx, ny), g0 in zip(self.points_mm, self.normals, self.gaps_um, strict=True):
            p = (px * _UM_PER_MM, py * _UM_PER_MM)
            q = (p[0] - g0 * nx, p[1] - g0 * ny)  # the probe face, fixed in the world
            p2 = (c * p[0] - s * p[1] + pose.x_um, s * p[0] + c * p[1] + pose.y_um)
            n2 = (c * nx - s * ny, s * nx + c * ny)
            out.append(
                (n2[0] * (p2[0] - q[0]) + n2[1] * (p2[1] - q[1])) / (n2[0] * nx + n2[1] * ny)
            )
        return (out[0], out[1], out[2])

    def pose_from_probes(self, probe_um: Triple) -> Pose:
        """The pose whose exact gaps are ``probe_um``: Newton from the linear solution."""
        a_inv = self._inverse_map
        d = np.asarray(probe_um, dtype=np.float64)
        if d.shape != (3,) or not np.all(np.isfinite(d)):
            raise ValueError("require three finite probe readings (µm)")
        v = a_inv @ (d - np.asarray(self.gaps_um))
        for _ in range(_NEWTON_STEPS):  # the Jacobian at rest is exact enough for quasi-Newton
            r = np.asarray(self.probes_from_pose(Pose(*map(float, v)))) - d
            v = v - a_inv @ r
        return Pose(float(v[0]), float(v[1]), float(v[2]))


@dataclass(frozen=True)
class ProbeErrors:
    """How a real set of probes deviates from the nominal geometry: what a simulator adds.

    ``noise_um`` is each probe's own white noise; ``common_noise_um`` a noise shared by
    probes 2 and 3 (one oscillator and reference, as in a multi-channel eddyNCDT unit), so
    it cancels in γ but not in y. The defaults give a pose noise of about 25 nm, 12 nm and
    0.14 µrad, what single readings need to reproduce Table III's closed-loop errors.
    """

    noise_um: Triple = (0.025, 0.004, 0.004)
    common_noise_um: float = 0.0117
    scale_error: Triple = (0.0, 0.0, 0.0)  # relative: a reading of d0 + Δ reads d0 + (1+s)Δ
    offset_um: Triple = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        values = (*self.noise_um, self.common_noise_um, *self.scale_error, *self.offset_um)
        if not all(math.isfinite(v) for v in values):
            raise ValueError("probe errors must be finite")
        if min(*self.noise_um, self.common_noise_um) < 0:
            raise ValueError("require probe noise >= 0")

    def read(self, geometry: ProbeGeometry, pose: Pose, rng: np.random.Generator) -> Triple:
        """Raw gaps (µm) a real probe set reports at the true ``pose``."""
        exact = np.asarray(geometry.probes_from_pose(pose))
        g0 = np.asarray(geometry.gaps_um)
        common = self.common_noise_um * rng.standard_normal()
        noise = np.asarray(self.noise_um) * rng.standard_normal(3) + np.array([0, common, common])
        d = g0 + (1.0 + np.asarray(self.scale_error)) * (exact - g0) + self.offset_um + noise
        return (float(d[0]), float(d[1]), float(d[2]))
