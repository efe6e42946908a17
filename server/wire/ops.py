"""The one table of operations between the web process and the stage process.

Each operation is declared here once: its name, its arguments (a frozen dataclass of
``server.wire.op_args``), its result (a codec), the refusals it may raise and what it
does. The stage process's server
(``server.wire.serve.Dispatcher``, handlers in ``server.stage_process.endpoint``) and the
web side's links (``server.wire.link.StageLink`` over Unix sockets,
``server.wire.local.LocalLink`` in one process) are both built from ``OPS``, and
``docs/architecture.md`` is checked against it by a test.

Two operations have transports of their own: ``halt`` goes down the halt socket (one line,
one byte back, served by a thread that does nothing else) and ``subscribe`` turns its
connection into the stream of snapshots and events.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Generic, Literal, TypeVar

from pydantic import TypeAdapter, ValidationError

from server.common.errors import (
    CalibrationError,
    ControlError,
    DeviceError,
    FaultError,
    LimitError,
    NotConnectedError,
    SettleTimeoutError,
)
from server.common.snapshot import StateSnapshot
from server.common.stage_info import ControllerRecord
from server.common.store import StorageError
from server.common.twin_status import TwinStatus
from server.wire.codec import (
    Codec,
    Columns,
    ColumnsCodec,
    Json,
    Plain,
    RecordCodec,
    SnapshotCodec,
    Window,
    WindowCodec,
    error_from_wire,
)
from server.wire.op_args import WINDOW_MAX_ROWS as WINDOW_MAX_ROWS
from server.wire.op_args import Axis as Axis
from server.wire.op_args import CalibrationArgs as CalibrationArgs
from server.wire.op_args import ClaimArgs as ClaimArgs
from server.wire.op_args import ControllerSetArgs as ControllerSetArgs
from server.wire.op_args import Hello as Hello
from server.wire.op_args import JogArgs as JogArgs
from server.wire.op_args import JogResult as JogResult
from server.wire.op_args import LoopModeName as LoopModeName
from server.wire.op_args import ModeArgs as ModeArgs
from server.wire.op_args import MoveArgs as MoveArgs
from server.wire.op_args import MoveIdArgs as MoveIdArgs
from server.wire.op_args import NoArgs as NoArgs
from server.wire.op_args import RefusalArgs as RefusalArgs
from server.wire.op_args import RevertArgs as RevertArgs
from server.wire.op_args import RunCancelArgs as RunCancelArgs
from server.wire.op_args import RunStartArgs as RunStartArgs
from server.wire.op_args import ScanStartArgs as ScanStartArgs
from server.wire.op_args import ScanStopArgs as ScanStopArgs
from server.wire.op_args import ServoArgs as ServoArgs
from server.wire.op_args import ServoResult as ServoResult
from server.wire.op_args import Source as Source
from server.wire.op_args import SubscribeArgs as SubscribeArgs
from server.wire.op_args import TwinArgs as TwinArgs
from server.wire.op_args import WaitArgs as WaitArgs
from server.wire.op_args import WindowArgs as WindowArgs
from sim.types import FloatArray

A = TypeVar("A")
R = TypeVar("R")
Transport = Literal["command", "halt", "stream"]
CALL_TIMEOUT_S = 5.0  # a command the stage process does not answer by then: 503
WAIT_MARGIN_S = 5.0  # a wait may take this much longer than its own timeout


@dataclass(frozen=True)
class Op(Generic[A, R]):
    """One operation: ``args`` in, ``result`` out, or one of ``errors``."""

    name: str
    args: type[A]
    result: Codec[R]
    errors: tuple[type[Exception], ...]
    doc: str
    changes_state: bool = True
    transport: Transport = "command"
    waits: bool = False  # its reply may take the args' ``timeout_s`` (plus WAIT_MARGIN_S)

    def reply_within_s(self, args: A) -> float:
        """How long the web side waits for the reply before answering 503."""
        if self.waits:
            return float(getattr(args, "timeout_s")) + WAIT_MARGIN_S  # noqa: B009
        return CALL_TIMEOUT_S


# --- the table --------------------------------------------------------------------------

_MOTION = (LimitError, FaultError, ControlError, NotConnectedError, ValueError)
_ACT = (FaultError, ControlError, NotConnectedError, ValueError)
_DICT: Codec[dict[str, Any]] = Json()

HELLO: Op[NoArgs, Hello] = Op(
    "hello",
    NoArgs,
    Plain(Hello),
    (),
    "who this stage process is, its stage, its kinematics, rate and clock",
    changes_state=False,
)
PROCESS: Op[NoArgs, dict[str, Any]] = Op(
    "process",
    NoArgs,
    _DICT,
    (),
    "pid, start time, uptime and ticks of the stage process",
    changes_state=False,
)
SNAPSHOT: Op[NoArgs, StateSnapshot] = Op(
    "snapshot", NoArgs, SnapshotCodec(), (), "the loop's latest snapshot", changes_state=False
)
KINEMATICS: Op[NoArgs, dict[str, Any]] = Op(
    "kinematics",
    NoArgs,
    _DICT,
    (),
    "the kinematics object in force (J, probes, model) and its version",
    changes_state=False,
)
MOVE: Op[MoveArgs, int] = Op(
    "move",
    MoveArgs,
    Plain(int),
    _MOTION,
    "validate and queue an absolute move; its "
    "move id (with controller_record, the controller records it too)",
)
JOG: Op[JogArgs, JogResult] = Op(
    "jog",
    JogArgs,
    Plain(JogResult),
    _MOTION,
    "move the commanded setpoint along one axis; the new setpoint and its move id",
)
SET_MODE: Op[ModeArgs, None] = Op(
    "set_mode",
    ModeArgs,
    Plain(type(None)),
    _ACT,
    "switch the end-effector loop (open, closed), answered once applied",
)
RESET: Op[Source, None] = Op(
    "reset",
    Source,
    Plain(type(None)),
    _ACT,
    "clear a halt or a fault; the setpoint becomes where the device holds",
)
SET_SERVO: Op[ServoArgs, ServoResult] = Op(
    "set_servo",
    ServoArgs,
    Plain(ServoResult),
    (*_ACT, DeviceError),
    "switch the inner servo of PZTs on or off while halted; the servo state read back",
)
HALT: Op[Source, None] = Op(
    "halt",
    Source,
    Plain(type(None)),
    (),
    "stop where the stage is, now; always accepted, from anyone",
    transport="halt",
)
WAIT_ON_TARGET: Op[WaitArgs, StateSnapshot] = Op(
    "wait_on_target",
    WaitArgs,
    SnapshotCodec(),
    (SettleTimeoutError, FaultError, NotConnectedError),
    "block until the move is on target; the snapshot then",
    changes_state=False,
    waits=True,
)
RUN_START: Op[RunStartArgs, int] = Op(
    "run_start",
    RunStartArgs,
    Plain(int),
    (*_ACT, StorageError),
    "hold the stage and start a run of one protocol; its run id",
)
RUN_CANCEL: Op[RunCancelArgs, bool] = Op(
    "run_cancel",
    RunCancelArgs,
    Plain(bool),
    (),
    "ask the run to stop after its current point; false when it is not running",
)
RUN_ACTIVE: Op[NoArgs, int | None] = Op(
    "run_active",
    NoArgs,
    Plain(int | None),
    (),
    "the id of the run in progress",
    changes_state=False,
)
CONTROL_HOLDER: Op[NoArgs, str | None] = Op(
    "control_holder",
    NoArgs,
    Plain(str | None),
    (),
    "the operator in control, None when free",
    changes_state=False,
)
CLAIM_CONTROL: Op[ClaimArgs, str | None] = Op(
    "claim_control",
    ClaimArgs,
    Plain(str | None),
    (ControlError, ValueError),
    "take control (from another only with force); the previous holder",
)
RELEASE_CONTROL: Op[Source, bool] = Op(
    "release_control",
    Source,
    Plain(bool),
    (),
    "give control up; false when the source does not hold it",
)
NOTE_REFUSAL: Op[RefusalArgs, None] = Op(
    "note_refusal",
    RefusalArgs,
    Plain(type(None)),
    (),
    "log a refusal decided on the web side (a 3D click's dry run) for every page",
)
CONTROLLER_GET: Op[NoArgs, dict[str, Any]] = Op(
    "controller_get",
    NoArgs,
    _DICT,
    (),
    "every parameter of the controller, unit-suffixed",
    changes_state=False,
)
CONTROLLER_SET: Op[ControllerSetArgs, dict[str, Any]] = Op(
    "controller_set",
    ControllerSetArgs,
    _DICT,
    (ValueError, *_ACT, StorageError),
    "change controller parameters between two ticks; all of them after",
)
RECORDER_WINDOW: Op[WindowArgs, Window] = Op(
    "recorder_window",
    WindowArgs,
    WindowCodec(),
    (ValueError,),
    "the recorder's rows in a window of loop time, named columns",
    changes_state=False,
)
MOVE_TRACE: Op[MoveIdArgs, Columns | None] = Op(
    "move_trace",
    MoveIdArgs,
    ColumnsCodec(optional=True),
    (),
    "a move's recorded rows, command to on target plus a margin",
    changes_state=False,
)
CONTROLLER_RECORD: Op[MoveIdArgs, ControllerRecord | None] = Op(
    "controller_record",
    MoveIdArgs,
    RecordCodec(),
    (FaultError,),
    "the controller's own record of a move, as far as read",
    changes_state=False,
)
CALIBRATION_APPLY: Op[CalibrationArgs, dict[str, Any]] = Op(
    "calibration_apply",
    CalibrationArgs,
    _DICT,
    (ValueError, CalibrationError, LimitError, *_ACT, StorageError),
    "apply a model: control, reachability and pose maps swap between two ticks",
)
CALIBRATION_REVERT: Op[RevertArgs, dict[str, Any]] = Op(
    "calibration_revert",
    RevertArgs,
    _DICT,
    (KeyError, ValueError, CalibrationError, LimitError, *_ACT, StorageError),
    "make a stored calibration version (or eq5) the one in force",
)
SUBSCRIBE: Op[SubscribeArgs, StateSnapshot] = Op(
    "subscribe",
    SubscribeArgs,
    SnapshotCodec(),
    (),
    "turn the connection into the stream: snapshots at hz and every new event",
    changes_state=False,
    transport="stream",
)


SCAN_START: Op[ScanStartArgs, int] = Op(
    "scan_start",
    ScanStartArgs,
    Plain(int),
    (*_ACT, LimitError, StorageError),
    "hold the stage and follow a verified scan path (streamed, or the wave generator); its id",
)
SCAN_STOP: Op[ScanStopArgs, bool] = Op(
    "scan_stop",
    ScanStopArgs,
    Plain(bool),
    (),
    "ask the scan to end where it is; false when it is not running",
)
SCAN_ACTIVE: Op[NoArgs, int | None] = Op(
    "scan_active", NoArgs, Plain(int | None), (), "the id of the scan in progress",
    changes_state=False,
)  # fmt: skip


TWIN: Op[TwinArgs, TwinStatus] = Op(
    "twin",
    TwinArgs,
    Plain(TwinStatus),
    (),
    "the digital twin: its state, residuals, levels and thresholds, active and recent alarms",
    changes_state=False,
)

OPS: tuple[Op[Any, Any], ...] = (
    HELLO, PROCESS, SNAPSHOT, KINEMATICS, MOVE, JOG, SET_MODE, RESET, SET_SERVO, HALT,
    WAIT_ON_TARGET,
    RUN_START, RUN_CANCEL, RUN_ACTIVE, CONTROL_HOLDER, CLAIM_CONTROL, RELEASE_CONTROL,
    NOTE_REFUSAL, CONTROLLER_GET, CONTROLLER_SET, RECORDER_WINDOW, MOVE_TRACE,
    CONTROLLER_RECORD, CALIBRATION_APPLY, CALIBRATION_REVERT, SUBSCRIBE,
    SCAN_START, SCAN_STOP, SCAN_ACTIVE, TWIN,
)  # fmt: skip
BY_NAME: dict[str, Op[Any, Any]] = {op.name: op for op in OPS}
if len(BY_NAME) != len(OPS):
    raise ImportError("two operations share a name")


_ARGS: dict[type[Any], TypeAdapter[Any]] = {}


def _adapter(kind: type[Any]) -> TypeAdapter[Any]:
    adapter = _ARGS.get(kind)
    if adapter is None:
        adapter = _ARGS[kind] = TypeAdapter(kind)
    return adapter


def encode_args(op: Op[A, R], args: A) -> Any:
    """``op``'s arguments as JSON."""
    return _adapter(op.args).dump_python(args, mode="json")


def decode_args(op: Op[A, R], data: Any) -> A:
    """``op``'s arguments from JSON; ValueError naming what is wrong."""
    try:
        args: A = _adapter(op.args).validate_python(data if data is not None else {})
    except ValidationError as exc:
        raise ValueError(str(exc).splitlines()[0] if exc.errors() else str(exc)) from None
    return args


def decode_result(op: Op[A, R], reply: dict[str, Any], rows: FloatArray | None) -> R:
    """``op``'s result from its reply, or the refusal it carries raised again."""
    if not reply.get("ok"):
        raise error_from_wire(reply.get("error", {}))
    return op.result.decode(reply.get("result"), rows)
