"""Each injected fault of the emulator, by the EMU command and by the CLI's flags, seen by
the GCS client over a real TCP socket; and ``microstage emulate`` as a process."""

from __future__ import annotations

import argparse
import math
import signal
import subprocess
import sys
import time

import pytest

from server.cli import emulate
from server.emulator import Faults
from server.emulator.faults import FaultSyntaxError
from server.gcs import controller as q
from server.gcs.errors import AnswerTimeoutError, ControllerError, LinkError
from tests.gcs.fixtures import (
    client_of,
    closed_loop,
    raw_socket,
    read_until,
    running_emulator,
    wait_until,
)


def test_latency_delays_every_answer() -> None:
    with running_emulator() as emu, client_of(emu) as ctl:
        ctl.link.write([b"EMU LATENCY 0.2\n"])
        t0 = time.monotonic()
        ctl.identify()
        ctl.axes()
        assert time.monotonic() - t0 >= 0.4
        ctl.link.write([b"EMU LATENCY 0\n"])


def test_a_dropped_answer_times_out_and_the_next_one_arrives() -> None:
    with running_emulator() as emu, client_of(emu, timeout_s=0.3) as ctl:
        ctl.link.write([b"EMU DROP 1\n"])
        with pytest.raises(AnswerTimeoutError):
            ctl.ask(q.positions(["1"]))
        assert set(ctl.ask(q.positions(["1", "2"]))) == {"1", "2"}


def test_when_err_is_dropped_too_the_client_closes_the_link() -> None:
    with running_emulator() as emu:
        with client_of(emu, timeout_s=0.3) as ctl:
            ctl.link.write([b"EMU DROP 2\n"])  # the query's answer and ERR?'s
            with pytest.raises(LinkError, match="no trustworthy answer"):
                ctl.ask(q.positions(["1"]))
            assert not ctl.link.connected
        # One client at a time: the emulator frees the slot once it has seen the close.
        wait_until(lambda: emu.session is not None and emu.session.closed.is_set(), 2.0)
        with client_of(emu) as ctl:
            assert ctl.axes() == ("1", "2", "3")


def test_drop_every_nth_answer() -> None:
    with running_emulator(Faults(drop_every=3)) as emu, client_of(emu, timeout_s=0.3) as ctl:
        assert ctl.identify()
        assert ctl.axes()
        with pytest.raises(AnswerTimeoutError):
            ctl.identify()  # the third answer
        # The ERR? after the timeout was answer 4 and 5 went through; 6 is dropped again.
        assert ctl.axes()
        with pytest.raises((AnswerTimeoutError, LinkError)):
            ctl.identify()


def test_disconnect_on_the_nth_command_which_is_not_executed() -> None:
    with running_emulator() as emu:
        closed_loop(emu.device)
        with client_of(emu) as ctl:
            ctl.link.write([b"EMU DISCONNECT 3\n"])
            ctl.link.write([b"MOV 1 1\n", b"MOV 1 2\n"])
            with pytest.raises(LinkError, match="closed"):
                ctl.link.query(b"MOV? 1\n")  # the third: the link is cut instead
        with client_of(emu) as ctl:  # the controller takes the next client
            assert ctl.ask(q.targets(["1"])) == {"1": 2.0}


def test_forced_error_refuses_the_next_set_command() -> None:
    with running_emulator() as emu, client_of(emu) as ctl:
        closed_loop(emu.device)
        held = ctl.ask(q.targets(["1"]))  # where the loop closed: the gauge, near 0
        ctl.link.write([b"EMU ERROR 302\n"])
        with pytest.raises(ControllerError) as info:
            ctl.move({"1": 4.0})
        assert info.value.code == 302
        assert ctl.ask(q.targets(["1"])) == held
        ctl.move({"1": 4.0})  # one-shot
        assert ctl.ask(q.targets(["1"])) == {"1": 4.0}


def test_frozen_and_nan_probe_channels() -> None:
    with running_emulator() as emu, client_of(emu) as ctl:
        first = ctl.ask(q.sensor_values(["4", "5", "6"]))
        ctl.link.write([b"EMU FREEZE 5\n", b"EMU NAN 6\n"])
        a = ctl.ask(q.sensor_values(["4", "5", "6"]))
        b = ctl.ask(q.sensor_values(["4", "5", "6"]))
        assert a["4"] != b["4"] != first["4"]  # a live probe is noisy
        assert a["5"] == b["5"]
        assert math.isnan(a["6"])
        assert math.isnan(b["6"])
        armed = ctl.link.query(b"EMU?\n")
        assert {"FREEZE=5", "NAN=6"} <= set(armed)
        ctl.link.write([b"EMU CLEAR\n"])
        c, d = (ctl.ask(q.sensor_values(["5", "6"])) for _ in range(2))
        assert c["5"] != d["5"]
        assert math.isfinite(c["6"])


@pytest.mark.parametrize(
    ("line", "code"),
    [(b"EMU\n", 26), (b"EMU BOGUS 1\n", 1), (b"EMU LATENCY -1\n", 17), (b"EMU NAN 9\n", 15)],
)
def test_bad_emu_lines_store_their_code(line: bytes, code: int) -> None:
    with running_emulator() as emu, raw_socket(emu) as sock:
        sock.sendall(line + b"ERR?\n")
        assert read_until(sock, b"\n") == f"{code}\n".encode()


CLI = [sys.executable, "-c", "import sys; from server.cli import main; sys.exit(main())"]


def _args(**kw: object) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    emulate.add_arguments(parser)
    ns = parser.parse_args([])
    for k, v in kw.items():
        setattr(ns, k, v)
    return ns


def test_flags_arm_the_same_faults() -> None:
    f = emulate.faults_from(
        _args(latency_s=0.1, drop_every=5, disconnect_after=7, force_error=17,
              freeze_channel=["4"], nan_channel=["5"])
    )  # fmt: skip
    assert (f.latency_s, f.drop_every, f.disconnect_in) == (0.1, 5, 7)
    assert (f.error_code, f.error_in, f.frozen, f.nan) == (17, 1, {"4"}, {"5"})
    with pytest.raises(FaultSyntaxError):
        emulate.faults_from(_args(nan_channel=["8"]))


def test_emulate_process_listens_takes_stdin_commands_and_stops_on_sigterm() -> None:
    proc = subprocess.Popen(
        [*CLI, "emulate", "--port", "0", "--latency-s", "0.01"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        assert proc.stdin is not None
        banner = proc.stdout.readline()
        assert "listening on 127.0.0.1:" in banner
        port = int(banner.rsplit(":", 1)[1])
        with _connected(port) as ctl:
            assert "E-727" in ctl.identify()
        proc.stdin.write("EMU?\n")
        proc.stdin.flush()
        assert proc.stdout.readline().strip() == "LATENCY=0.01"
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=10)
        assert proc.returncode == 0
        assert "servo:" in out
        assert "cycles" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_emulate_refuses_bad_flags() -> None:
    run = subprocess.run(
        [*CLI, "emulate", "--freeze-channel", "99"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert run.returncode == 2
    assert "channel" in run.stderr


def _connected(port: int):  # type: ignore[no-untyped-def]
    from contextlib import contextmanager

    from server.gcs import Connection, Controller

    @contextmanager
    def cm():  # type: ignore[no-untyped-def]
        link = Connection("127.0.0.1", port, 2.0)
        link.connect()
        try:
            yield Controller(link)
        finally:
            link.close()

    return cm()
