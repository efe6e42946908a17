"""The controller's own recorder (DRR?) in a move's trace, over real TCP against
the emulator: armed in the move's tick, read back a bounded chunk per tick inside that
tick's one round trip, its values those of the emulator's servo; a cut link fails the
record at once; the simulated stage refuses the request; the whole console serves it."""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.common.errors import FaultError, NotConnectedError
from server.common.settings import Settings
from server.common.stage_info import ControllerRecord
from server.emulator import EmulatedController, EmulatorServer
from server.emulator.recorder import DataRecorder
from server.emulator.servo import Servo
from server.gcs import recording
from server.in_process import create_app as create_console
from server.stage_process.backends import RecordingStage
from server.stage_process.backends.gcs import GCSStage
from server.stage_process.main import serve
from server.stage_process.service import StageService
from server.web_process.app import create_app
from server.wire.link import StageLink
from sim.plant import SimulatedStage
from sim.types import Actuators
from tests.gcs.fixtures import running_emulator, wait_until

TOLERANCE_UM = 0.02  # the emulator's on-target tolerance (0x07000900)


def _stage(emu: EmulatorServer, **kw: Any) -> GCSStage:
    stage = GCSStage("127.0.0.1", emu.port, timeout_s=1.0, **kw)
    stage.connect()
    return stage


def _record_move(
    stage: GCSStage, target: Actuators, move_id: int = 1, max_ticks: int = 5000
) -> tuple[ControllerRecord, list[int], list[int]]:
    """Arm, send ``target`` and tick until the record is complete; the record, the round
    trips of each tick and the rows each tick's DRR? asked for."""
    ticket = stage.arm_record()
    stage.bind_record(ticket, move_id)
    trips: list[int] = []
    chunk_rows: list[int] = []
    for _ in range(max_ticks):
        before = stage.link.round_trips
        read_before = _read(stage, move_id)
        stage.exchange(target, 0.004)
        trips.append(stage.link.round_trips - before)
        chunk_rows.append(_read(stage, move_id) - read_before)
        rec = stage.controller_record(move_id)
        assert rec is not None
        assert rec.state not in ("failed", "cancelled"), rec.error
        if rec.complete:
            return rec, trips, chunk_rows
        time.sleep(0.002)  # a tick every few ms, as the loop at 250 Hz
    raise AssertionError(f"record not complete after {max_ticks} ticks: {rec}")


def _read(stage: GCSStage, move_id: int) -> int:
    rec = stage.controller_record(move_id)
    return 0 if rec is None else len(rec.values)


def test_plan_records_whole_signals_while_the_tables_last() -> None:
    axes = ("1", "2", "3")
    names = [t.name for t in recording.plan_tables(axes, 8)]
    assert names == [f"gauge_{k}_um" for k in (1, 2, 3)] + [f"voltage_{k}_v" for k in (1, 2, 3)]
    full = recording.plan_tables(axes, 16)
    assert [t.name for t in full][6:] == [f"commanded_{k}_um" for k in (1, 2, 3)]
    firsts = [(t.number, t.axis, t.option) for t in full][::3]
    assert firsts == [(1, "1", 2), (4, "1", 7), (7, "1", 1)]
    assert recording.plan_tables(axes, 2) == ()


def test_a_recorded_move_gets_servo_rate_columns_matching_the_emulator() -> None:
    with running_emulator() as emu:
        stage = _stage(emu)
        assert isinstance(stage, RecordingStage)
        # 20 kHz servo, 8 tables of 32 768 points: RTR 2 holds the longest record (2 s).
        assert stage.info.controller_record_hz == pytest.approx(10_000.0)
        assert stage.info.learned["record"]["rtr_cycles"] == 2  # type: ignore[index]
        start = stage.exchange(None, 0.004).strain_um
        target = Actuators(3.0, 5.0, 1.5)
        rec, trips, chunk_rows = _record_move(stage, target)
        device = emu.device
        assert device.counts["DRT"] == 1
        assert device.counts["DRR?"] > 3
        # The rate and the spacing come from the DRR? header: SAMPLE_TIME = RTR x cycle.
        cycle_s = 1.0 / device.servo.rate_hz
        assert device.servo.recorder.rate_cycles == 2
        assert rec.rate_hz == pytest.approx(1.0 / (device.servo.recorder.rate_cycles * cycle_s))
        t = rec.times_s()
        assert np.allclose(np.diff(t), 2 * cycle_s)
        assert rec.names[:3] == ("gauge_1_um", "gauge_2_um", "gauge_3_um")
        assert rec.sources[0] == "Actual Position of axis 1"  # NAME0, parsed
        assert len(rec.values) == rec.points
        gauge = rec.values[:, :3]
        # It starts at the move's command (the old position) and ends on target: the servo's.
        assert np.allclose(gauge[0], start, atol=0.05)
        assert np.allclose(gauge[-1], target, atol=TOLERANCE_UM)
        assert np.abs(gauge[-20:] - np.asarray(target)).max() < TOLERANCE_UM
        # The voltage at the end is the one the emulator's piezo holds now (it holds still).
        volts = rec.values[-1, 3:6]
        assert np.allclose(volts, device.plant.volts, atol=0.05)
        # Long enough to cover the step (more than the settle window and the margin).
        assert rec.points / rec.rate_hz > 0.02
        # Every tick stayed one round trip, and no chunk exceeded its bound.
        assert set(trips) == {1}
        assert max(chunk_rows) <= stage.record_settings.chunk_points
        stage.close()


def test_the_record_starts_on_the_console_clock_at_the_moves_command() -> None:
    with running_emulator() as emu:
        stage = _stage(emu)
        stage.exchange(None, 0.004)
        ticket = stage.arm_record()
        stage.bind_record(ticket, 7)
        before = time.monotonic() - stage._t0
        r = stage.exchange(Actuators(4.0, 4.0, 4.0), 0.004)  # the move's tick
        rec = stage.controller_record(7)
        assert rec is not None
        assert rec.state == "armed"
        # Between the tick's write and its readings, which share the console's clock.
        assert before <= rec.t0_s - rec.t0_uncertainty_s <= rec.t0_s <= r.t_s
        assert emu.device.servo.recorder.running  # trigger 4, just before the MOV
        stage.close()


def test_arming_waits_for_a_mov_then_arms_at_once() -> None:
    with running_emulator() as emu:
        stage = _stage(emu)
        here = stage.held_targets()
        stage.exchange(here, 0.004)
        ticket = stage.arm_record()
        for _ in range(3 * stage.record_settings.arm_within_ticks):
            stage.exchange(here, 0.004)  # the move is not admitted yet: its MOV may follow
        assert emu.device.counts["DRT"] == 0
        stage.bind_record(ticket, 3)
        for _ in range(stage.record_settings.arm_within_ticks):
            stage.exchange(here, 0.004)  # the move commands nothing new: no MOV
        assert emu.device.counts["DRT"] == 0
        stage.exchange(here, 0.004)
        assert emu.device.counts["DRT"] == 1
        assert emu.device.servo.recorder.running
        stage.close()


def test_one_record_at_a_time_and_a_cancelled_one_arms_nothing() -> None:
    with running_emulator() as emu:
        stage = _stage(emu)
        ticket = stage.arm_record()
        with pytest.raises(FaultError, match="busy"):
            stage.arm_record()
        stage.cancel_record(ticket)  # the move was refused
        stage.exchange(Actuators(2.0, 2.0, 2.0), 0.004)
        assert emu.device.counts["DRT"] == 0
        stage.bind_record(stage.arm_record(), 2)  # free again
        stage.close()


def test_a_cut_link_during_the_read_fails_the_record_at_once() -> None:
    with running_emulator() as emu:
        stage = _stage(emu, record_settings=recording.Settings(chunk_points=8))
        stage.bind_record(stage.arm_record(), 5)
        target = Actuators(3.0, 3.0, 3.0)

        def reading() -> bool:
            stage.exchange(target, 0.004)
            rec = stage.controller_record(5)
            return rec is not None and rec.state == "reading" and len(rec.values) > 0

        wait_until(reading, 5.0, "the record to be read")
        emu.device.execute("EMU DISCONNECT 1")
        t0 = time.monotonic()
        with pytest.raises(NotConnectedError):
            stage.exchange(target, 0.004)
        took = time.monotonic() - t0
        rec = stage.controller_record(5)
        assert rec is not None
        assert rec.state == "failed"
        assert not rec.complete
        assert rec.error is not None
        assert "lost" in rec.error
        assert 0 < len(rec.values) < rec.points  # what was read is kept
        assert took < 0.5  # a clear error, not the 1 s answer timeout
        stage.connect()  # a new record may be taken after reconnecting
        stage.bind_record(stage.arm_record(), 6)
        stage.close()


def test_the_emulator_samples_every_rtr_cycles_whatever_its_chunks() -> None:
    servo = Servo(SimulatedStage(seed=0))
    rec: DataRecorder = servo.recorder
    rec.set_rate(3)
    rec.start()
    with servo.lock:
        for _ in range(9):
            servo._advance(10)  # 90 cycles in chunks that are no multiple of RTR
    assert rec.count == 30


@contextmanager
def _console(data_dir: Path, **kw: Any) -> Iterator[TestClient]:
    settings = Settings(data_dir=data_dir, view3d=False, realtime=False, **kw)
    with TestClient(create_console(settings)) as client:
        yield client


def test_the_simulated_stage_refuses_a_controller_record(tmp_path: Path) -> None:
    with _console(tmp_path, clock="virtual") as client:
        body = {"x_um": 0.0, "y_um": 0.0, "gamma_urad": -300.0, "controller_record": True}
        reply = client.post("/api/move", json=body)
        assert reply.status_code == 409, reply.text
        assert "no controller recorder" in reply.json()["detail"]
        assert client.get("/api/state").json()["move_id"] == 0  # and nothing moved


@pytest.mark.slow
def test_the_console_serves_the_record_in_the_moves_trace(tmp_path: Path) -> None:
    # The default 2 s answer timeout: console, emulator (whose servo works harder while it
    # records) and this test's polling share one interpreter on a shared machine.
    with running_emulator() as emu, _console(
        tmp_path, stage="gcs", stage_options={"address": f"127.0.0.1:{emu.port}"}, loop_hz=250,
    ) as client:  # fmt: skip
        body = {"x_um": 2.0, "y_um": -1.0, "gamma_urad": -400.0, "wait": True, "timeout_s": 5}
        reply = client.post("/api/move", json={**body, "controller_record": True})
        assert reply.status_code == 200, reply.text
        move_id = reply.json()["move_id"]
        busy = client.post("/api/move", json={**body, "controller_record": True})
        if busy.status_code != 200:  # the first is still being read: one at a time
            assert busy.status_code == 409, busy.text
            assert "busy" in busy.json()["detail"]

        def trace() -> dict[str, Any]:
            got = client.get(f"/api/moves/{move_id}/trace")
            assert got.status_code == 200, got.text
            body: dict[str, Any] = got.json()
            return body

        first = trace()["controller"]
        assert first["state"] in ("armed", "reading", "complete")

        def read() -> bool:
            time.sleep(0.05)  # each poll encodes the whole trace, in this interpreter
            ctl = trace()["controller"]
            assert ctl["state"] in ("armed", "reading", "complete"), ctl["error"]
            return bool(ctl["complete"])

        try:
            wait_until(read, 10.0, "the record to be read")
        except AssertionError:
            ctl = trace()["controller"]
            raise AssertionError({k: v for k, v in ctl.items() if k != "columns"}) from None
        got = trace()
        ctl, console = got["controller"], got["columns"]
        assert ctl["rate_hz"] == pytest.approx(10_000.0)
        assert ctl["error"] is None
        cols = ctl["columns"]
        assert set(cols) == {"t_s", *(f"gauge_{k}_um" for k in (1, 2, 3)),
                             *(f"voltage_{k}_v" for k in (1, 2, 3))}  # fmt: skip
        assert all(len(v) == ctl["points"] == ctl["points_read"] for v in cols.values())
        # On the console's clock: the record starts with the MOV that armed it (the move's
        # own, whose answer the move's first row is; or one a tick or a stall earlier),
        # and runs past the move's first row to its end. Its gauge ends where the
        # console's strain readings settled.
        t = cols["t_s"]
        assert 0 < t[0] <= console["t_s"][0] < t[-1]
        assert ctl["t0_uncertainty_s"] < 0.5
        for k in (1, 2, 3):
            assert cols[f"gauge_{k}_um"][-1] == pytest.approx(
                console[f"strain_l{k}_um"][-1], abs=0.03
            )
        assert not any(math.isnan(v) for v in cols["gauge_1_um"])


def test_the_emulator_answers_drl_with_the_points_recorded() -> None:
    device = EmulatedController(seed=0)
    assert device.execute("DRL? 1") == ["1=0"]
    device.servo.recorder.start()
    with device.servo.lock:
        device.servo._advance(25)
    assert device.execute("DRL? 1 2") == ["1=25", "2=25"]
    assert device.execute("DRL? 9") is None
    assert device.error == 57


@pytest.mark.slow
def test_the_record_crosses_the_process_boundary(tmp_path: Path) -> None:
    """The web side's StageLink asks the stage side's ops (here in one interpreter, over
    the same Unix sockets ``microstage serve`` uses) to arm and to hand the record over."""
    ipc_dir = Path(tempfile.mkdtemp(prefix="drr-"))  # short: a Unix socket path is limited
    with running_emulator() as emu:
        common: dict[str, Any] = {
            "stage": "gcs", "stage_options": {"address": f"127.0.0.1:{emu.port}"},
            "data_dir": tmp_path, "view3d": False, "realtime": False, "loop_hz": 250,
        }  # fmt: skip
        service = StageService(Settings(**common))
        service.start()
        server = serve(service, ipc_dir)
        try:
            with TestClient(create_app(Settings(**common, ipc_dir=ipc_dir))) as client:
                link = client.app.state.stage  # type: ignore[attr-defined]
                assert isinstance(link, StageLink)
                assert link.down_reason is None  # the app waited for it at start-up
                body = {"x_um": -1.0, "y_um": 1.0, "gamma_urad": -350.0, "wait": True}
                reply = client.post("/api/move", json={**body, "controller_record": True})
                assert reply.status_code == 200, reply.text
                move_id = reply.json()["move_id"]

                def controller() -> dict[str, Any]:
                    time.sleep(0.05)
                    block: dict[str, Any] = client.get(f"/api/moves/{move_id}/trace").json()[
                        "controller"
                    ]
                    return block

                wait_until(lambda: controller()["complete"], 10.0, "the record over the link")
                ctl = controller()
                assert ctl["points_read"] == ctl["points"] > 100
                assert ctl["sources"]["gauge_1_um"] == "Actual Position of axis 1"
                direct = service.console.stage.controller_record(move_id)  # type: ignore[attr-defined]
                assert np.array_equal(direct.values[:, 0], ctl["columns"]["gauge_1_um"])
                assert np.allclose(direct.times_s(), ctl["columns"]["t_s"])
                plain = client.post("/api/move", json=body)  # no record asked: none given
                assert plain.status_code == 200
                trace = client.get(f"/api/moves/{plain.json()['move_id']}/trace").json()
                assert "controller" not in trace
        finally:
            server.close()
            service.stop()


def test_a_recorder_that_stops_short_is_read_to_its_end_never_past_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """DRR? never asks beyond what DRL? confirmed (the controller would answer nothing and
    the tick would wait out a timeout): a memory that fills before the move's end gives a
    record cut where the recorder stopped."""
    monkeypatch.setattr("server.emulator.recorder.CAPACITY", 150)  # 15 ms at 10 kHz
    with running_emulator() as emu:
        stage = _stage(emu, record_settings=recording.Settings(margin_s=0.1))
        stage.exchange(None, 0.004)
        rec, trips, _ = _record_move(stage, Actuators(6.0, 6.0, 6.0))
        assert len(rec.values) == rec.points == 150
        assert set(trips) == {1}
        assert emu.device.error == 0  # no DRR? refused with 77
        stage.close()


def test_the_record_ends_on_target_only_after_the_command_took_effect() -> None:
    """ONT? read in the arming tick, or true from the start, does not end the record at
    once: a controller may answer it before its servo took the new target."""

    def armed() -> recording.Recording:
        rec = recording.Recording(recording.plan_tables(("1", "2", "3"), 8), 1e4,
                                  recording.Settings(margin_s=0.02))  # fmt: skip
        assert rec.arm_lines(with_move=True)[-1] == b"ERR?\n"
        rec.took_arm([["0"]], 1.000, 1.002, stop_due=False)
        assert rec.state == "armed"
        return rec

    def end_after(rec: recording.Recording, flags: list[bool]) -> int | None:
        for k, flag in enumerate(flags):
            rec.took_readings(1.002 + 0.004 * k, flag)
            if rec.read_lines(10.0):  # past any end: reading starts once the end is known
                return k
        return None

    assert end_after(armed(), [True, False, True]) == 2  # left the target, came back
    assert end_after(armed(), [True, True, True, True, True]) == 3  # a step within tolerance
    assert end_after(armed(), [False, False]) is None
    # Armed by an earlier MOV (the tick before the move's own): on target there does not
    # end it; only once the move's targets have gone out does ONT? count.
    early = armed()
    early.targets_um = (5.0, 5.0, 5.0)
    for k in range(6):
        early.took_readings(1.002 + 0.004 * k, True, (1.0, 1.0, 1.0))
    assert not early.read_lines(10.0)
    early.took_readings(1.03, False, (5.0, 5.0, 5.1))  # the move's command, corrected
    early.took_readings(1.04, True, (5.0, 5.0, 5.1))
    assert early.read_lines(10.0)


def _drr_answer(offset: int, n: int, dim: int) -> list[str]:
    header = ["# VERSION = 1", f"# DIM = {dim}", "# SAMPLE_TIME = 1.000000e-04",
              f"# NDATA = {n}", "# END_HEADER"]  # fmt: skip
    return header + [" ".join(f"{offset + i}.0" for _ in range(dim)) for i in range(n)]


def test_a_slow_chunk_tick_halves_the_chunk_and_a_fast_one_doubles_it_back() -> None:
    tables = recording.plan_tables(("1", "2", "3"), 8)
    rec = recording.Recording(tables, 1e4, recording.Settings(chunk_points=64),
                              tick_budget_s=0.002)  # fmt: skip
    rec.arm_lines(with_move=True)
    rec.took_arm([["0"]], 0.0, 0.001, stop_due=False)
    rec.took_readings(0.001, False)
    rec.took_readings(0.005, True)  # on target: the record ends 20 ms later
    assert rec.read_lines(0.01) == [b"DRL? 1\n"]  # the margin: only the count
    rec.took_reads([["1=1000"]], 0.01, 0.001)
    asked = []
    for tick_s in (0.003, 0.003, 0.0005, 0.0005, 0.0005):
        (drr, _drl) = rec.read_lines(1.0)
        offset, n = (int(v) for v in drr.split()[1:3])
        asked.append(n)
        rec.took_reads([_drr_answer(offset, n, len(tables)), ["1=1000"]], 1.0, tick_s)
    assert asked == [64, 32, 16, 32, 64]
    assert rec.read == sum(asked)
    assert rec.view()[5][64, 0] == 65.0  # rows in order: offset 65 is the 65th row


def test_a_mov_every_tick_does_not_restart_the_record() -> None:
    """In closed loop every tick sends a MOV: the trigger chosen from HDR? (4 here, the
    E-727 lists no 6) starts the record once, and the MOVs after it never restart it
    (trigger 1 would, at each of them)."""
    with running_emulator() as emu:
        stage = _stage(emu)
        assert stage.info.learned["record"]["trigger"] == 4  # type: ignore[index]
        recorder = emu.device.servo.recorder
        stage.bind_record(stage.arm_record(), 9)
        counts: list[int] = []
        for k in range(400):
            target = Actuators(3.0 + 1e-3 * (k % 7), 3.0, 3.0)  # a correction every tick
            stage.exchange(target, 0.004)
            counts.append(recorder.count)
            rec = stage.controller_record(9)
            assert rec is not None
            assert rec.state not in ("failed", "cancelled"), rec.error
            if rec.complete:
                break
            time.sleep(0.002)
        assert rec.complete
        assert emu.device.counts["DRT"] == 1
        assert counts == sorted(counts)  # never restarted
        stage.close()
