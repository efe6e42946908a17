"""The data recorder: sample rate, unit-named columns, a move's trace, windows, CSV."""

from __future__ import annotations

import csv
import io
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.common.columns import COLUMNS
from server.stage_process.console import StageConsole
from server.stage_process.recorder import Recorder

UNITS = ("_s", "_um", "_urad", "_v", "_bool", "_int")
TARGET = {"x_um": 3.0, "y_um": -2.0, "gamma_urad": -380.0}


def test_every_column_name_ends_in_its_unit() -> None:
    assert all(name.endswith(UNITS) for name in COLUMNS)
    assert len(set(COLUMNS)) == len(COLUMNS)


def test_the_ring_holds_a_minute_at_the_loop_rate(loop: StageConsole) -> None:
    assert loop.loop.recorder.size >= 60 * loop.rate_hz


def test_a_moves_trace_runs_from_its_command_to_on_target(client: TestClient) -> None:
    moved = client.post("/api/move", json={**TARGET, "wait": True}).json()
    body = client.get(f"/api/moves/{moved['move_id']}/trace").json()
    assert body["move_id"] == moved["move_id"]
    assert body["rate_hz"] == 1000.0
    assert body["settled"] is True
    cols = body["columns"]
    t = np.asarray(cols["t_s"])
    assert np.allclose(np.diff(t), 1e-3)  # one row per tick, at the loop rate
    assert cols["setpoint_x_um"][-1] == TARGET["x_um"]
    assert cols["on_target_bool"][-1] == 1.0
    assert cols["true_gamma_urad"][-1] == pytest.approx(TARGET["gamma_urad"], abs=15)
    assert all(v == moved["move_id"] for v in cols["move_id_int"])
    assert set(cols) == set(COLUMNS)


def test_a_move_not_in_the_ring_is_404(client: TestClient) -> None:
    assert client.get("/api/moves/999/trace").status_code == 404


def test_a_window_as_json_columns_and_as_csv(client: TestClient, loop: StageConsole) -> None:
    loop.advance(0.2)
    t_now = loop.snapshot().t_s
    q = {"since_s": t_now - 0.1, "until_s": t_now, "columns": "strain_l1_um,probe2_um"}
    body = client.get("/api/recorder", params=q).json()
    assert list(body["columns"]) == ["t_s", "strain_l1_um", "probe2_um"]
    assert 99 <= len(body["columns"]["t_s"]) <= 101
    text = client.get("/api/recorder", params={**q, "format": "csv"}).text
    rows = list(csv.reader(io.StringIO(text)))
    assert rows[0] == ["t_s", "strain_l1_um", "probe2_um"]
    assert len(rows) - 1 == len(body["columns"]["t_s"])


@pytest.mark.parametrize(
    "params",
    [{"columns": "nonsense_um"}, {"format": "xml"}, {"since_s": "nan"}],
)
def test_bad_recorder_queries_are_422(client: TestClient, params: dict[str, str]) -> None:
    assert client.get("/api/recorder", params=params).status_code == 422


def test_the_ring_wraps_and_keeps_the_newest() -> None:
    rec = Recorder(rate_hz=100.0, seconds=1.0)
    for i in range(250):
        rec.add([i / 100.0] + [0.0] * (len(COLUMNS) - 1), move_id=1, on_target=False)
    _, rows, every = rec.window(None, None)
    assert every == 1
    assert len(rows) == 100
    assert rows[0, 0] == pytest.approx(1.5)
    assert rows[-1, 0] == pytest.approx(2.49)


def test_reads_never_see_a_row_the_writer_is_overwriting() -> None:
    """The loop writes without a lock: a read racing a wrapping writer returns only whole,
    consecutive rows (each row here is its tick number in every column)."""
    import threading

    rec = Recorder(rate_hz=100.0, seconds=0.5)  # 50 rows: the writer laps it constantly
    stop = threading.Event()

    def write() -> None:
        tick = 0
        while not stop.is_set():
            rec.add(np.full(len(COLUMNS), float(tick)), move_id=1, on_target=False)
            tick += 1
            if tick % 20 == 0:
                time.sleep(0)  # let the reader run mid-lap, not only when the GIL's interval ends

    writer = threading.Thread(target=write)
    writer.start()
    try:
        reads = attempts = 0
        while reads < 500:
            attempts += 1
            assert attempts < 200_000, f"only {reads} reads kept a row"
            _, rows, _ = rec.window(None, None)
            if len(rows) == 0:  # every row copied was overwritten meanwhile: dropped, not torn
                continue
            reads += 1
            assert np.all(rows == rows[:, :1]), "a torn row"
            assert np.all(np.diff(rows[:, 0]) == 1.0), "rows out of order"
    finally:
        stop.set()
        writer.join()


def test_a_window_costs_what_it_returns_and_names_each_column_once() -> None:
    rec = Recorder(rate_hz=100.0, seconds=1.0)
    for i in range(100):
        rec.add([i / 100.0] + [float(i)] * (len(COLUMNS) - 1), move_id=1, on_target=False)
    names, rows, every = rec.window(None, None, ["t_s", "measured_x_um"] * 1000, max_rows=10)
    assert names == ["t_s", "measured_x_um"]
    assert rows.shape == (10, 2)
    assert every == 10
    assert np.allclose(np.diff(rows[:, 0]), 0.1)  # every tenth tick, in order
    with pytest.raises(ValueError, match="unknown recorder column"):
        rec.window(None, None, ["t_s", "voltage_l9_v"])


def test_a_repeated_column_query_is_asked_once(client: TestClient) -> None:
    reply = client.get("/api/recorder", params={"columns": ",".join(["measured_x_um"] * 200)})
    assert reply.status_code == 200, reply.text
    assert list(reply.json()["columns"]) == ["t_s", "measured_x_um"]
