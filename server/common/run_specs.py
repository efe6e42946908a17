"""What a client asks of the stage as typed, strict models: poses and the run kinds.

One model per run kind, used as it is by the REST API (the body of ``POST /api/runs``), by
the wire to the stage process (``server.wire.ops.RUN_START``) and by the stage process's
executor (``server.stage_process.run_kinds``). Requests are strict (no bool or string
silently becoming a number), forbid unknown fields and accept finite floats only.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Discriminator, Field, Tag

from sim.engine import POINT_SETTLE_S
from sim.types import Pose

# Far beyond any stroke of this stage: bounds here catch typos (mm for µm), not limits.
MAX_UM = 1000.0
MAX_URAD = 100_000.0

Um = Annotated[float, Field(ge=-MAX_UM, le=MAX_UM, allow_inf_nan=False)]
Urad = Annotated[float, Field(ge=-MAX_URAD, le=MAX_URAD, allow_inf_nan=False)]
LoopName = Literal["open", "closed"]


def _integral(value: object) -> object:
    """JSON Schema's integer includes 70.0; a bool or a string is still refused."""
    if isinstance(value, float) and not isinstance(value, bool) and value.is_integer():
        return int(value)
    return value


Integral = BeforeValidator(_integral)


class _Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid")


class PoseIn(_Strict):
    """A pose relative to rest: x, y in µm, gamma (rotation about z) in µrad."""

    x_um: Um
    y_um: Um
    gamma_urad: Urad

    def pose(self) -> Pose:
        return Pose(self.x_um, self.y_um, self.gamma_urad)


Seed = Annotated[int, Field(ge=0, le=2**31 - 1), Integral]
Readings = Annotated[int, Field(ge=1, le=200), Integral]
SettleS = Annotated[float, Field(ge=0, le=2, allow_inf_nan=False)]
StepUm = Annotated[float, Field(ge=0.1, le=10, allow_inf_nan=False)]


class RandomPointsRunIn(_Strict):
    """Tables II/III: ``n`` random reachable points, per loop mode."""

    kind: Literal["random_points"] = "random_points"
    n: Annotated[int, Field(ge=1, le=100), Integral] = 11
    seed: Seed = 1
    loop: Literal["open", "closed", "both"] = "both"
    settle_s: SettleS = POINT_SETTLE_S  # after on target, before the reading
    settle_timeout_s: Annotated[float, Field(gt=0, le=60, allow_inf_nan=False)] = 5.0


class SweepRunIn(_Strict):
    """Figure 5: PZT ``pzt`` over 0…``stroke_um`` in ``step_um`` steps, open loop."""

    kind: Literal["sweep"]
    pzt: Annotated[int, Field(ge=1, le=3), Integral] = 1
    stroke_um: Annotated[float, Field(gt=0, le=MAX_UM, allow_inf_nan=False)] = 10.0
    step_um: StepUm = 1.0
    settle_s: SettleS = 0.05
    readings: Readings = 20


class StepRunIn(_Strict):
    """The response to ``desired`` from rest, recorded for ``duration_s``, per loop mode."""

    kind: Literal["step"]
    desired: PoseIn
    loop: Literal["open", "closed", "both"] = "both"
    duration_s: Annotated[float, Field(gt=0, le=10, allow_inf_nan=False)] = 0.3
    seed: Seed = 1


class CalibrateRunIn(_Strict):
    """A ``design`` (sweeps, random) fitted with ``model`` and validated on held-out points."""

    kind: Literal["calibrate"]
    design: Literal["sweeps", "random"] = "sweeps"
    model: Literal["linear", "quadratic"] = "linear"
    seed: Seed = 1
    n_design: Annotated[int, Field(ge=12, le=500), Integral] = 60
    step_um: StepUm = 1.0
    repeats: Annotated[int, Field(ge=1, le=10), Integral] = 2
    readings: Readings = 20
    n_holdout: Annotated[int, Field(ge=1, le=500), Integral] = 40
    settle_s: SettleS = 0.05


def _run_kind(value: Any) -> str | None:
    """The tag of a run body; a body without ``kind`` is the paper's random-points run.
    None (not an object, or a tag that is not text) makes the body invalid: a 422."""
    kind = value.get("kind", "random_points") if isinstance(value, dict) else None
    if isinstance(value, BaseModel):
        kind = getattr(value, "kind", None)
    return kind if isinstance(kind, str) else None


RunSpec = Annotated[
    Annotated[RandomPointsRunIn, Tag("random_points")]
    | Annotated[SweepRunIn, Tag("sweep")]
    | Annotated[StepRunIn, Tag("step")]
    | Annotated[CalibrateRunIn, Tag("calibrate")],
    Discriminator(_run_kind),
]


RunSpecModel = RandomPointsRunIn | SweepRunIn | StepRunIn | CalibrateRunIn
RunLoop = Literal["open", "closed", "both"]
RUN_KINDS: tuple[str, ...] = ("random_points", "sweep", "step", "calibrate")


def loop_modes(loop: RunLoop) -> tuple[Literal["open", "closed"], ...]:
    """The loop modes a run's ``loop`` names, in the order the run visits them."""
    return ("open", "closed") if loop == "both" else (loop,)
