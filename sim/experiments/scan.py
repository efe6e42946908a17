"""A scan followed by the simulated stage on the virtual clock: verify, go, measure.

Protocol: the path is verified (``sim.scan.verify``) at the controller's rate and refused
if it breaks a limit. A fresh simulated stage (``sim.engine_kernel.KernelSession``)
moves to the path's start point to point, waits on target and settles (the closed
loop's estimate of the model error converges at rest, ~0.15 s); then the path is
streamed into the control law, one sample per outer tick: the reference with its
velocity and acceleration, and with ``feedforward`` the servo's lag inverted
(``ServoModel``: r + m₁ ṙ + m₂ r̈). Sample k is the reference at t_k; the targets it
gives hold over [t_k, t_k+1), and the pose read at t_k (measured by the probes, and
the truth) is compared with sample k. After the last sample the controller holds there.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.controller import ControllerConfig, LoopMode
from sim.engine_kernel import KernelSession
from sim.plant import PlantParams
from sim.scan.limits import STREAM_CORRECTION_PER_S, ScanLimits, ServoModel
from sim.scan.metrics import TrackingMetrics, tracking_metrics
from sim.scan.path import Trajectory, build_path, sample
from sim.scan.spec import ScanSpec
from sim.scan.verdict import Verification
from sim.scan.verify import verify
from sim.types import FloatArray, Pose

DEFAULT_SETTLE_S = 0.3  # at the start point, before the stream: as Tables II/III
_ARRIVE_TIMEOUT_S = 2.0


class ScanRefusedError(ValueError):
    """A path that breaks a limit; ``verification`` names each one."""

    def __init__(self, verification: Verification) -> None:
        self.verification = verification
        lines = "".join(f"\n  - {v.message}" for v in verification.violations)
        s = verification.time_scale
        fix = "no time scale fits it" if s is None else f"it fits {s:g} times slower"
        super().__init__(f"scan refused ({fix}):{lines}")


@dataclass(frozen=True)
class ScanRecord:
    """What was commanded and seen at every sample of the trajectory (x µm, y µm, γ µrad)."""

    trajectory: Trajectory
    measured: FloatArray  # (n, 3) the probes' pose
    true: FloatArray  # (n, 3) the simulator's truth
    targets_um: FloatArray  # (n, 3) the actuator targets sent at each sample


@dataclass(frozen=True)
class ScanResult:
    """A scan's verification, record and tracking metrics."""

    spec: ScanSpec
    loop: LoopMode
    feedforward: bool
    verification: Verification
    record: ScanRecord
    metrics: TrackingMetrics
    seed: int

    def to_dict(self) -> dict[str, Any]:
        """``summary`` and ``lines`` (the metrics), with the scan and its verification."""
        v = self.verification
        return {
            "spec": self.spec.to_dict(),
            "loop": self.loop,
            "feedforward": self.feedforward,
            "seed": self.seed,
            "rate_hz": self.record.trajectory.rate_hz,
            "duration_s": self.record.trajectory.duration_s,
            "verification": {
                "ok": v.ok,
                "time_scale": v.time_scale,
                "violations": [x.to_dict() for x in v.violations],
                "worst": v.worst.to_dict(),
            },
            **self.metrics.to_dict(),
        }


def follow(
    session: KernelSession,
    trajectory: Trajectory,
    feedforward: ServoModel | None,
    settle_s: float = DEFAULT_SETTLE_S,
    correction_per_s: float = STREAM_CORRECTION_PER_S,
) -> ScanRecord:
    """Stream ``trajectory`` into the session's controller (module docstring), unverified:
    the caller has verified it. ``feedforward`` None streams the reference alone;
    ``correction_per_s`` is the closed loop's correction rate meanwhile."""
    ctrl, stage = session.controller, session.stage
    rate = ctrl.config.rate_hz
    if abs(trajectory.rate_hz - rate) > 1e-9 * rate:
        raise ValueError(
            f"the trajectory is sampled at {trajectory.rate_hz:g} Hz; the "
            f"controller runs at {rate:g} Hz"
        )
    start = Pose(*(float(v) for v in trajectory.position[0]))
    if not session.wait_on_target(session.move(start), _ARRIVE_TIMEOUT_S):
        raise RuntimeError(f"the stage did not reach the path's start {tuple(start)}")
    session.dwell(settle_s)
    lag = feedforward.lag_s if feedforward is not None else (0.0, 0.0, 0.0)
    lag2 = feedforward.lag2_s2 if feedforward is not None else (0.0, 0.0, 0.0)
    ctrl.start_stream(ctrl.reference, lag, lag2, correction_per_s)
    n, dt = len(trajectory), 1.0 / rate
    measured, true, targets = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    pos, vel, acc = trajectory.position, trajectory.velocity, trajectory.acceleration
    r = stage.readings()
    for k in range(n):
        measured[k], true[k] = r.sensor_pose, r.true_pose
        ctrl.stream(pos[k], vel[k], acc[k])
        out = ctrl.update(r.strain_um, r.sensor_pose, dt)
        targets[k] = out.targets_um
        r = stage.advance(out.targets_um, dt)
    ctrl.end_stream()
    session.loop.readings, session.loop.output = r, out
    return ScanRecord(trajectory, measured, true, targets)


def run_scan(
    spec: ScanSpec,
    loop: LoopMode = "closed",
    feedforward: bool = True,
    seed: int = 1,
    *,
    params: PlantParams | None = None,
    config: ControllerConfig | None = None,
    limits: ScanLimits | None = None,
    servo: ServoModel | None = None,
    settle_s: float = DEFAULT_SETTLE_S,
    correction_per_s: float = STREAM_CORRECTION_PER_S,
    check: bool = True,
) -> ScanResult:
    """Verify ``spec``, then follow it on a fresh simulated stage (module docstring).

    Raises ``ScanRefusedError`` when it breaks a limit; ``check=False`` runs it anyway
    (a bench measuring what a refused path would do), its verification still reported.
    """
    session = KernelSession(seed=seed, params=params, config=config)
    session.set_mode(loop)
    cfg = session.controller.config
    sm = servo if servo is not None else ServoModel()
    ver = verify(
        spec,
        cfg.rate_hz,
        feedforward=feedforward,
        model=session.controller.model,
        stroke=cfg.stroke,
        limits=limits,
        servo=sm,
    )
    if check and not ver.ok:
        raise ScanRefusedError(ver)
    traj = sample(build_path(spec), cfg.rate_hz)
    rec = follow(session, traj, sm if feedforward else None, settle_s, correction_per_s)
    metrics = tracking_metrics(traj, rec.measured, rec.true)
    return ScanResult(spec, loop, feedforward, ver, rec, metrics, seed)
