"""The stage process's wire format: snapshots, refusals and recorder blobs survive the trip."""

from __future__ import annotations

import json
import socket
import threading

import numpy as np
import pytest

from server.common.errors import (
    ControlError,
    DeviceError,
    FaultError,
    LimitError,
    NotConnectedError,
)
from server.common.store import StorageError
from server.stage_process.console import StageConsole
from server.wire import codec
from server.wire import framing as ipc
from sim.types import Pose
from sim.workspace import Violation


def test_a_snapshot_survives_json(loop: StageConsole) -> None:
    loop.request_move(Pose(1.0, -1.0, -300.0), "test")
    snap = loop.advance(0.02)
    back = codec.snapshot_from_wire(json.loads(json.dumps(codec.snapshot_to_wire(snap))))
    assert back == snap


@pytest.mark.parametrize(
    "error",
    [
        LimitError("PZT2 below 0", (Violation(2, "min", 0.0, -1.5),)),
        FaultError("halted"),
        NotConnectedError("gone"),
        ControlError("alice holds control"),
        StorageError("disk full"),
        DeviceError(302, "Voltage out of limits", "MOV"),
        ValueError("pose must be finite"),
    ],
)
def test_a_refusal_is_raised_again_as_its_own_class(error: Exception) -> None:
    back = codec.error_from_wire(json.loads(json.dumps(codec.error_to_wire(error))))
    assert type(back) is type(error)
    assert str(back) == str(error)
    if isinstance(error, LimitError):
        assert isinstance(back, LimitError)
        assert back.violations == error.violations
    if isinstance(error, DeviceError):
        assert isinstance(back, DeviceError)
        assert (back.code, back.text, back.command) == (302, "Voltage out of limits", "MOV")


def test_an_unknown_error_is_a_runtime_error_naming_it() -> None:
    back = codec.error_from_wire({"type": "ZeroDivisionError", "message": "x"})
    assert isinstance(back, RuntimeError)
    assert "ZeroDivisionError" in str(back)


def test_a_subclass_of_a_known_refusal_crosses_as_that_refusal() -> None:
    class TooFastError(ValueError):
        pass

    back = codec.error_from_wire(codec.error_to_wire(TooFastError("velocity over the limit")))
    assert type(back) is ValueError
    assert str(back) == "velocity over the limit"


def test_frames_and_blobs_cross_a_socket_pair() -> None:
    a, b = socket.socketpair()
    rows = np.arange(12.0).reshape(4, 3)
    sent = threading.Thread(
        target=lambda: (
            ipc.send(a, {"op": "x", "nan": float("nan")}),
            ipc.send_reply(a, {"ok": True, "result": {"columns": ["p", "q", "r"]}}, rows),
        )
    )
    sent.start()
    first = ipc.receive(b)
    assert first["op"] == "x"
    assert np.isnan(first["nan"])  # a lost sensor's NaN crosses as NaN
    meta, back = ipc.receive_reply(b)
    assert meta["blob"]["nbytes"] == rows.nbytes
    assert meta["result"] == {"columns": ["p", "q", "r"]}
    assert back is not None
    assert np.array_equal(back, rows)
    sent.join()
    a.close()
    with pytest.raises(ConnectionError):
        ipc.receive(b)
    b.close()


def test_an_oversized_frame_is_refused_before_it_is_read() -> None:
    a, b = socket.socketpair()
    a.sendall(ipc._HEADER.pack(ipc.MAX_FRAME + 1))
    with pytest.raises(ipc.ProtocolError):
        ipc.receive(b)
    a.close()
    b.close()
