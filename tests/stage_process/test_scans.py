"""Scans on the live stage: streamed into the loop on the simulated stage (virtual clock,
so the loop steps exactly while the scan waits), played by the emulated controller's wave
generator (wall clock, over TCP); held like a run, stopped by a halt at once, recorded."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from server.common.columns import COLUMNS, INDEX
from server.common.errors import FaultError, LimitError
from server.common.scan_specs import ScanIn
from server.common.settings import Settings
from server.common.store import scan_files
from server.emulator import EmulatorServer, Firmware
from server.stage_process.service import StageService
from server.stage_process.stream_feed import StreamFeed, samples_seen
from sim import control_law as law
from sim.scan import build_path, sample
from sim.types import Pose
from tests.gcs.fixtures import running_emulator

TARGET_UM = 0.020  # issue 24: true RMS per line at 10 lines/s, closed loop with feed-forward
RASTER = {"line_rate_hz": 10.0, "lines": 6, "points_per_line": 50}


@pytest.fixture
def service(tmp_path: Path) -> Iterator[StageService]:
    svc = StageService(Settings(data_dir=tmp_path, realtime=False, clock="virtual"))
    svc.start()
    yield svc
    svc.stop()


def _start(svc: StageService, source: str = "alice", **fields: Any) -> int:
    body = ScanIn.model_validate({**RASTER, **fields})
    return svc.scans.start(body, source, svc.console.loop.kinematics_version)


def _until(condition: Any, timeout_s: float = 60.0, what: str = "") -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.005)


def _finished(svc: StageService, scan_id: int, timeout_s: float = 120.0) -> dict[str, Any]:
    _until(lambda: svc.scans.active_id is None, timeout_s, f"scan {scan_id} to end")
    rec = svc.store.scan(scan_id)
    assert rec is not None
    return rec


def test_a_raster_streamed_closed_loop_with_feed_forward_tracks_within_the_target(
    service: StageService,
) -> None:
    rec = _finished(service, _start(service))
    assert (rec["status"], rec["method"]) == ("completed", "stream"), rec["message"]
    lines = rec["lines"]
    assert [ln["line"] for ln in lines] == list(range(6))
    assert max(ln["rms_true_um"] for ln in lines) <= TARGET_UM
    # The probes add their own noise (25 nm, 12 nm a reading): measured above the truth.
    assert all(ln["rms_measured_um"] > ln["rms_true_um"] for ln in lines)
    assert rec["summary"]["samples"] == sum(ln["samples"] for ln in lines)
    snap = service.console.advance(0.01)  # the virtual clock: apply what the scan queued last
    assert (snap.mode, snap.owner, snap.halted) == ("open", None, False)  # mode put back
    end = build_path(ScanIn.model_validate(RASTER).to_spec()).evaluate(np.array([1e9]))[0][0]
    assert snap.setpoint == pytest.approx(Pose(*end), abs=1e-6)  # holding the path's end


def test_the_record_is_hdf5_with_units_and_csv_a_row_per_sample(service: StageService) -> None:
    scan_id = _start(service)
    rec = _finished(service, scan_id)
    h5_path, csv_path = scan_files(service.store.path.parent, scan_id)
    n = len(sample(build_path(ScanIn.model_validate(RASTER).to_spec()), 1000.0))
    with h5py.File(h5_path) as f:
        samples = f["samples"]
        assert samples["commanded_x_um"].attrs["unit"] == "µm"
        assert samples["measured_gamma_urad"].attrs["unit"] == "µrad"
        assert samples["target_l1_um"].shape == (n,)
        assert np.isfinite(samples["true_x_um"][:]).all()
        assert f.attrs["scan_id"] == scan_id
        assert f.attrs["stage"] == "sim"
        assert "t_s" in f["trace"]  # the console's own ticks over the scan
        assert len(f["segments"]["kind"]) == len(
            build_path(ScanIn.model_validate(RASTER).to_spec()).segments
        )
    rows = csv_path.read_text().splitlines()
    assert rows[0].startswith("scan_id,t_s,segment_int,line_int,data_bool,commanded_x_um")
    assert len(rows) == n + 1
    assert rec["summary"]["samples"] == sum(int(r.split(",")[4]) for r in rows[1:])


def test_a_halt_stops_the_stream_at_once_and_the_scan_keeps_what_it_followed(
    service: StageService,
) -> None:
    scan_id = _start(service, lines=20)
    _until(lambda: service.store.scan(scan_id)["progress"].get("phase") == "streaming",
           what="the stream")  # fmt: skip
    service.console.halt("bob")  # anyone may halt
    rec = _finished(service, scan_id)
    assert rec["status"] == "cancelled"
    assert rec["message"] == "stopped by a halt"
    snap = service.console.advance(0.01)
    assert snap.halted
    assert snap.owner is None  # the stage is free again, halted until a reset
    n = len(sample(build_path(ScanIn.model_validate({**RASTER, "lines": 20}).to_spec()), 1e3))
    h5_path, _ = scan_files(service.store.path.parent, scan_id)
    with h5py.File(h5_path) as f:
        assert 0 < len(f["samples"]["t_s"]) < n


def test_stop_ends_the_stream_where_it_is_and_the_stage_holds(service: StageService) -> None:
    scan_id = _start(service, lines=20)
    _until(lambda: service.store.scan(scan_id)["progress"].get("phase") == "streaming",
           what="the stream")  # fmt: skip
    assert service.scans.stop(scan_id, "alice")
    rec = _finished(service, scan_id)
    assert (rec["status"], rec["message"]) == ("cancelled", "cancelled by request")
    assert not service.console.advance(0.01).halted
    assert not service.scans.stop(scan_id, "alice")  # over: nothing to stop


def test_a_scan_holds_the_stage_like_a_run(service: StageService) -> None:
    scan_id = _start(service, lines=20)
    _until(lambda: service.console.snapshot().owner is not None, what="the hold")
    with pytest.raises(FaultError, match=f"held by run:scan-{scan_id}"):
        service.console.request_move(Pose(1.0, 0.0, -300.0), "alice")
    with pytest.raises(FaultError, match=f"scan {scan_id} is in progress"):
        _start(service)
    service.scans.stop(scan_id, "alice")
    _finished(service, scan_id)


def test_a_path_verified_against_other_kinematics_is_refused_before_anything_moves(
    service: StageService,
) -> None:
    before = service.console.snapshot()
    body = ScanIn.model_validate(RASTER)
    with pytest.raises(FaultError, match="kinematics changed"):
        service.scans.start(body, "alice", service.console.loop.kinematics_version + 1)
    assert service.store.scans() == []
    assert service.console.snapshot().setpoint == before.setpoint


def test_a_late_tick_streams_the_middle_of_its_periods_and_passes_over_the_rest() -> None:
    traj = sample(build_path(ScanIn.model_validate(RASTER).to_spec()), 1000.0)
    feed = StreamFeed(traj)
    state = np.zeros(law.N_STATE)
    state[law.S_STREAM] = 1.0  # the controller streams
    tv = np.zeros(200)
    assert feed.put(state, tv, 1e-3)
    assert not feed.took(1e-3)
    assert (feed.k, feed.skipped) == (1, 0)
    assert feed.put(state, tv, 3e-3)  # three periods long: sample 2 holds over 1 … 4 ms
    assert state[law.S_SPOS : law.S_SPOS + 3] == pytest.approx(traj.position[2])
    feed.took(3e-3)
    assert (feed.k, feed.skipped) == (4, 2)


def test_the_recorder_rows_map_back_to_the_samples_they_streamed() -> None:
    """Row j holds the readings sample k's update used (t = t0 + k T) and row j + 1 the
    targets it sent; a late tick's passed-over samples stay NaN, and nothing after the
    last sample streamed (a halt) is taken for one."""
    t0, period = 2.5, 1e-3
    times = t0 + period * np.array([-1, 0, 1, 2, 5, 6, 7, 8])  # a tick 3 periods late
    rows = np.full((len(times), len(COLUMNS)), 0.0)
    rows[:, 0] = times
    rows[:, INDEX["measured_x_um"]] = np.arange(len(times)) + 0.5
    rows[:, INDEX["target_l1_um"]] = 10 * np.arange(len(times))
    measured, true, targets = samples_seen(rows, t0, period, 8, streamed=7)
    assert true[0].tolist() == [0.0, 0.0, 0.0]
    assert measured[:, 0].tolist()[:3] == [1.5, 2.5, 3.5]
    assert targets[:, 0].tolist()[:3] == [20.0, 30.0, 40.0]
    assert np.isnan(measured[3:5]).all()  # passed over by the late tick
    assert measured[5, 0] == 4.5
    assert np.isnan(measured[7:]).all()  # not streamed


@contextmanager
def _on_emulator(data_dir: Path, **emulator: Any) -> Iterator[tuple[EmulatorServer, StageService]]:
    """An emulated controller and a stage service on it (wall clock), stopped after."""
    with running_emulator(**emulator) as emu:
        opts = {"address": f"127.0.0.1:{emu.port}"}
        svc = StageService(Settings(data_dir=data_dir, realtime=False, stage="gcs",
                                    stage_options=opts))  # type: ignore[arg-type]  # fmt: skip
        svc.start()
        try:
            yield emu, svc
        finally:
            svc.stop()


@pytest.mark.slow
def test_a_raster_played_by_the_wave_generator_completes_and_its_record_is_read_back(
    tmp_path: Path,
) -> None:
    with _on_emulator(tmp_path) as (emu, svc):
        mark = len(emu.device.received)
        scan_id = _start(svc, lines=4)
        rec = _finished(svc, scan_id)
        sent = list(emu.device.received)[mark:]
        snap = svc.console.snapshot()
    assert (rec["status"], rec["method"]) == ("completed", "wave"), rec["message"]
    # While the generator owned the axes the console sent no MOV (error 73 otherwise).
    go = next(i for i, c in enumerate(sent) if c.startswith("WGO 1 1"))
    stopped = max(i for i, c in enumerate(sent) if c == "#9")  # the poll that found it done
    assert not any(c.startswith("MOV ") for c in sent[go:stopped])
    assert any(c.startswith("GWD? ") for c in sent[:go])  # the tables were read back first
    lines = rec["lines"]
    assert all(ln["rms_true_um"] is None for ln in lines)  # the controller cannot know
    assert all(ln["rms_gauge_um"] < 0.05 for ln in lines)  # its gauges followed the path
    h5_path, _ = scan_files(tmp_path, scan_id)
    with h5py.File(h5_path) as f:
        assert len(f["controller"]["gauge_1_um"]) > 0
        assert f["controller"].attrs["wtr_cycles"] == 20
    assert not snap.halted
    assert snap.owner is None


@pytest.mark.slow
def test_a_halt_stops_the_wave_generator_at_once(tmp_path: Path) -> None:
    with _on_emulator(tmp_path) as (emu, svc):
        scan_id = _start(svc, lines=40)
        _until(lambda: svc.store.scan(scan_id)["progress"].get("phase") == "running",
               what="the generator")  # fmt: skip
        svc.console.halt("bob")
        _until(lambda: emu.device.execute_byte(9) == b"0", 1.0, "#24 to stop the generators")
        rec = _finished(svc, scan_id)
        snap = svc.console.snapshot()
    assert rec["status"] == "cancelled"
    assert rec["message"] == "stopped by a halt"
    assert snap.halted


def test_a_generator_stopped_by_someone_else_is_not_reported_completed(tmp_path: Path) -> None:
    with _on_emulator(tmp_path) as (emu, svc):
        scan_id = _start(svc, lines=40)
        _until(lambda: svc.store.scan(scan_id)["progress"].get("phase") == "running",
               what="the generator")  # fmt: skip
        emu.device.execute("WGO 1 0 2 0 3 0")  # another client of the controller
        assert emu.device.error == 0
        rec = _finished(svc, scan_id)
    assert rec["status"] == "cancelled"
    assert "wave generator stopped at" in rec["message"]
    assert "not by this console" in rec["message"]


@pytest.mark.slow
def test_a_path_longer_than_the_wave_tables_is_refused_before_anything_moves(
    tmp_path: Path,
) -> None:
    with _on_emulator(tmp_path, firmware=Firmware(wave_table_points=100)) as (emu, svc):
        mark = len(emu.device.received)
        with pytest.raises(LimitError, match=r"tables hold 100 \(WMS\?\)"):
            _start(svc, lines=4)
        sent = list(emu.device.received)[mark:]
    assert not any(c.startswith(("MOV ", "WAV ", "WGO ")) for c in sent)
