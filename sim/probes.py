"""The three eddy-current probes: raw gap readings (µm) from the pose, and the pose back.

Each probe faces a flat target fixed to the platform and reads the gap along its own axis.
Probe 1 faces x; probes 2 and 3 face y at ±``lever_mm`` either side of the centre, so their
sum gives y and their difference gives γ (the paper's three eddyNCDT 3700 probes; their
placement is not given, this is the usual one for an x-y-θ stage). The exact gap is the
ray-plane intersection of the probe axis with the rotated target plane; the pose comes
back by Newton from the linearised map, and ``ProbeErrors`` lets a simulated device read
with noise, scale and offset errors that the console's nominal ``ProbeGeometry`` does not
know about. The server's tick runs the same arithmetic compiled (``sim.plant.kernel``,
registered by ``sim.plant.bind`` through ``use_compiled``); this module stays its
reference, equal to the bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from sim.types import FloatArray, Pose

Triple = tuple[float, float, float]
# ``sim.plant.kernel._probe_pose`` compiled (v, gaps_at, pose_at on the packed geometry; 1
# when a gap is not finite), registered by ``sim.plant.bind`` (``use_compiled``); None
# until then and in a process that never binds the simulator (a hardware stage process).
CompiledPose = Callable[[FloatArray, FloatArray, int, int], int]
compiled_pose: CompiledPose | None = None


def use_compiled(pose: CompiledPose | None) -> None:
    """Register (or, with None, withdraw) the compiled ``ProbeGeometry.pose_into``."""
    global compiled_pose
    compiled_pose = pose


_URAD = 1e-6
_UM_PER_MM = 1e3
_NEWTON_STEPS = 6  # at most; each quasi-Newton step gains a factor ~γ (1e-3)
_CONVERGED_UM = 1e-9  # a step this small leaves an error ~γ (1e-3) times smaller: 1e-12 µm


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
    def _inverse_map(self) -> tuple[float, ...]:
        """The rest Jacobian's inverse, row-major, as floats (scalar Python beats numpy on
        3x3 by an order of magnitude, and this runs every tick of the console's loop)."""
        inv = np.linalg.inv(self.linear_map())
        return tuple(float(v) for v in inv.ravel())

    @cached_property
    def _rays(self) -> tuple[tuple[float, float, float, float, float, float], ...]:
        """Per probe: target point p (µm, platform frame), direction n, probe face q (µm)."""
        rays = []
        for (px, py), (nx, ny), g0 in zip(self.points_mm, self.normals, self.gaps_um, strict=True):
            p = (px * _UM_PER_MM, py * _UM_PER_MM)
            rays.append((p[0], p[1], nx, ny, p[0] - g0 * nx, p[1] - g0 * ny))
        return tuple(rays)

    @cached_property
    def packed(self) -> FloatArray:
        """The geometry as one float64 vector (``sim.plant.kernel.PG_*``): per probe p, n, q
        (``_rays``), the rest inverse (row-major), the stand-offs. Read-only."""
        v = np.array([*(x for ray in self._rays for x in ray), *self._inverse_map,
                      *self.gaps_um], dtype=np.float64)  # fmt: skip
        v.setflags(write=False)
        return v

    def _solve_linear(self, r0: float, r1: float, r2: float) -> Triple:
        """A⁻¹ r: the pose change that changes the gaps by r at rest."""
        a = self._inverse_map
        return (
            a[0] * r0 + a[1] * r1 + a[2] * r2,
            a[3] * r0 + a[4] * r1 + a[5] * r2,
            a[6] * r0 + a[7] * r1 + a[8] * r2,
        )

    def _gaps(self, x_um: float, y_um: float, gamma_urad: float) -> Triple:
        """Exact gaps (µm): each probe's ray against the rotated, shifted target plane."""
        g = gamma_urad * _URAD
        c, s = math.cos(g), math.sin(g)
        out = []
        for px, py, nx, ny, qx, qy in self._rays:
            n2x, n2y = c * nx - s * ny, s * nx + c * ny  # target normal, rotated
            p2x, p2y = c * px - s * py + x_um - qx, s * px + c * py + y_um - qy
            out.append((n2x * p2x + n2y * p2y) / (n2x * nx + n2y * ny))
        return (out[0], out[1], out[2])

    def probes_from_pose(self, pose: Pose) -> Triple:
        """Exact gaps (µm) at ``pose``: probe ray against the rotated, shifted target plane."""
        return self._gaps(pose[0], pose[1], pose[2])

    def pose_from_probes(self, probe_um: Triple) -> Pose:
        """The pose whose exact gaps are ``probe_um``: quasi-Newton from the linear solution
        (the rest Jacobian is exact to ~γ, so each step gains ~1e-3), in scalar floats."""
        if len(probe_um) != 3:
            raise ValueError("require three finite probe readings (µm)")
        d0, d1, d2 = (float(v) for v in probe_um)
        if not (math.isfinite(d0) and math.isfinite(d1) and math.isfinite(d2)):
            raise ValueError("require three finite probe readings (µm)")
        g = self.gaps_um
        x, y, gam = self._solve_linear(d0 - g[0], d1 - g[1], d2 - g[2])
        for _ in range(_NEWTON_STEPS):
            e0, e1, e2 = self._gaps(x, y, gam)
            dx, dy, dg = self._solve_linear(e0 - d0, e1 - d1, e2 - d2)
            x, y, gam = x - dx, y - dy, gam - dg
            if abs(dx) < _CONVERGED_UM and abs(dy) < _CONVERGED_UM and abs(dg) < _CONVERGED_UM:
                break
        return Pose(x, y, gam)

    def pose_into(self, v: FloatArray, gaps_at: int, pose_at: int) -> None:
        """``pose_from_probes`` of the gaps v[gaps_at:+3] into v[pose_at:+3] (x µm, y µm,
        γ µrad), compiled once the simulator is loaded: the server's per-tick path.
        ValueError, and v unchanged, for a gap that is not finite."""
        fast = compiled_pose
        if fast is None:
            v[pose_at : pose_at + 3] = self.pose_from_probes(v[gaps_at : gaps_at + 3].tolist())
        elif fast(self.packed, v, gaps_at, pose_at):
            raise ValueError("require three finite probe readings (µm)")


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

    @cached_property
    def packed(self) -> FloatArray:
        """The errors as one float64 vector (``sim.plant.kernel.PE_*`` less ``PG_N``): noise,
        common noise, scale, offset. Read-only."""
        v = np.array([*self.noise_um, self.common_noise_um, *self.scale_error, *self.offset_um],
                     dtype=np.float64)  # fmt: skip
        v.setflags(write=False)
        return v

    def read(self, geometry: ProbeGeometry, pose: Pose, rng: np.random.Generator) -> Triple:
        """Raw gaps (µm) a real probe set reports at the true ``pose``."""
        # One draw of four: the shared noise first, then each probe's (the order of
        # rng.standard_normal() then rng.standard_normal(3)).
        return self.read_z(geometry, pose, rng.standard_normal(4).tolist())

    def read_z(self, geometry: ProbeGeometry, pose: Pose, z: list[float]) -> Triple:
        """``read`` with its four unit normal draws given (shared, then one per probe)."""
        e = geometry.probes_from_pose(pose)
        g0 = geometry.gaps_um
        common = self.common_noise_um * z[0]
        n, k, off = self.noise_um, self.scale_error, self.offset_um
        return (
            g0[0] + (1.0 + k[0]) * (e[0] - g0[0]) + off[0] + n[0] * z[1],
            g0[1] + (1.0 + k[1]) * (e[1] - g0[1]) + off[1] + (n[1] * z[2] + common),
            g0[2] + (1.0 + k[2]) * (e[2] - g0[2]) + off[2] + (n[2] * z[3] + common),
        )
