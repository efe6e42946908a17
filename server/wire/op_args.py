"""The arguments and plain results of the stage operations (``server.wire.ops``): one
frozen dataclass each, encoded on the wire by pydantic as ``ops.encode_args`` does."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from server.common.calibrations import Version
from server.common.run_specs import RunSpec
from server.common.scan_specs import ScanIn
from server.common.stage_info import StageInfo
from sim.types import Pose

Axis = Literal["x", "y", "gamma"]
LoopModeName = Literal["open", "closed"]


@dataclass(frozen=True)
class NoArgs:
    """An operation that takes nothing."""


@dataclass(frozen=True)
class Source:
    """Who asks (an identity of ``server.common.identity``, labelled)."""

    source: str


@dataclass(frozen=True)
class MoveArgs:
    pose: Pose
    source: str
    controller_record: bool = False  # also the controller's own record of it (GCS DRR?)


@dataclass(frozen=True)
class JogArgs:
    axis: Axis
    step: float  # µm for x and y, µrad for gamma
    source: str


@dataclass(frozen=True)
class JogResult:
    pose: Pose
    move_id: int


@dataclass(frozen=True)
class ModeArgs:
    mode: LoopModeName
    source: str


@dataclass(frozen=True)
class ServoArgs:
    pzts: tuple[int, ...]  # 1-3
    on: bool
    source: str


@dataclass(frozen=True)
class ServoResult:
    servo_on: tuple[bool, bool, bool]  # PZT 1-3, read back


@dataclass(frozen=True)
class WaitArgs:
    move_id: int
    timeout_s: float


@dataclass(frozen=True)
class MoveIdArgs:
    move_id: int


@dataclass(frozen=True)
class RunStartArgs:
    spec: RunSpec
    source: str


@dataclass(frozen=True)
class RunCancelArgs:
    run_id: int
    source: str


@dataclass(frozen=True)
class RefusalArgs:
    source: str
    reason: str
    pose: Pose


@dataclass(frozen=True)
class ClaimArgs:
    source: str
    force: bool = False


# A window the web side asks for comes decimated to at most this many rows, and names each
# column once: what it costs the stage process is bounded by what it returns.
WINDOW_MAX_ROWS = 20_000


@dataclass(frozen=True)
class WindowArgs:
    since_s: float | None
    until_s: float | None
    columns: list[str] | None
    max_rows: int = WINDOW_MAX_ROWS


@dataclass(frozen=True)
class ControllerSetArgs:
    changes: dict[str, float]
    source: str


@dataclass(frozen=True)
class CalibrationArgs:
    model: dict[str, Any]
    source: str
    validation: dict[str, Any] | None = None


@dataclass(frozen=True)
class RevertArgs:
    version: Version
    source: str


@dataclass(frozen=True)
class SubscribeArgs:
    hz: float = 100.0
    since_seq: int | None = None  # events after this one first (None: from now on)


@dataclass(frozen=True)
class Hello:
    """What the web side needs once: the process, the stage, the kinematics, the clock."""

    process: dict[str, Any]
    info: StageInfo
    kinematics: dict[str, Any]
    rate_hz: float
    clock: Literal["wall", "virtual"]
    epoch: str = field(default="")  # the stage process's identity: its events' numbering


@dataclass(frozen=True)
class ScanStartArgs:
    scan: ScanIn
    source: str
    kinematics_version: int  # the version the web side verified the path against


@dataclass(frozen=True)
class ScanStopArgs:
    scan_id: int
    source: str


@dataclass(frozen=True)
class TwinArgs:
    since_s: float | None = None  # the pose residual's history after this loop time
