"""The stage process's wire format: snapshots, refusals and recorder blobs survive the trip."""

from __future__ import annotations

import json
import socket
import threading

import numpy as np
import pytest

from server import ipc
from server.loop import ControlLoop
from server.loop_state import ControlError
from server.stages import DeviceError, FaultError, LimitError, NotConnectedError
from server.store import StorageError
from sim.types import Pose
from sim.workspace import Violation


def test_a_snapshot_survives_json(loop: ControlLoop) -> None:
    loop.request_move(Pose(1.0, -1.0, -300.0), "test")
    snap = loop.advance(0.02)
    back = ipc.snapshot_from_wire(json.loads(json.dumps(ipc.snapshot_to_wire(snap))))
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
    back = ipc.error_from_wire(json.loads(json.dumps(ipc.error_to_wire(error))))
    assert type(back) is type(error)
    assert str(back) == str(error)
    if isinstance(error, LimitError):
        assert isinstance(back, LimitError)
        assert back.violations == error.violations
    if isinstance(error, DeviceError):
        assert isinstance(back, DeviceError)
        assert (back.code, back.text, back.command) == (302, "Voltage out of limits", "MOV")


def test_an_unknown_error_is_a_runtime_error_naming_it() -> None:
    back = ipc.error_from_wire({"type": "KeyError", "message": "x"})
    assert isinstance(back, RuntimeError)
    assert "KeyError" in str(back)


def test_frames_and_blobs_cross_a_socket_pair() -> None:
    a, b = socket.socketpair()
    rows = np.arange(12.0).reshape(4, 3)
    sent = threading.Thread(
        target=lambda: (
            ipc.send(a, {"op": "x", "nan": float("nan")}),
            ipc.send_blob(a, ipc.Blob({"columns": ["p", "q", "r"]}, rows)),
        )
    )
    sent.start()
    first = ipc.receive(b)
    assert first["op"] == "x"
    assert np.isnan(first["nan"])  # a lost sensor's NaN crosses as NaN
    meta = ipc.receive(b)
    assert meta["blob"] == rows.nbytes
    assert np.array_equal(ipc.receive_blob(b, meta["result"]), rows)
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
