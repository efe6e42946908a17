"""The motor records over Channel Access: a client drives .VAL, waits for .DMOV, reads .RBV
within .RDBD, halts with .STOP and sees .LVIO on an unreachable target."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from caproto.threading.client import Context

from server.epics.ioc import StageIoc
from server.stage_process.service import StageService
from tests.epics.conftest import PREFIX, START, TEST, wait_until


@pytest.fixture
def ca() -> Iterator[Context]:
    context = Context()
    try:
        yield context
    finally:
        context.disconnect()


def pv(ca: Context, name: str) -> Any:
    (channel,) = ca.get_pvs(PREFIX + name, timeout=5.0)
    channel.wait_for_connection(timeout=5.0)
    return channel


def value(ca: Context, name: str) -> Any:
    data = pv(ca, name).read(timeout=5.0).data
    return data[0] if len(data) == 1 else data


def text(ca: Context, name: str) -> str:
    """A CHAR array (or a STRING) as text, as ``caget -S`` shows it."""
    raw = pv(ca, name).read(timeout=5.0).data
    if len(raw) and isinstance(raw[0], bytes):
        return str(raw[0].decode())
    return bytes(raw).rstrip(b"\0").decode("utf-8")


def test_val_moves_the_axis_and_dmov_says_when_it_is_there(
    ca: Context, at_start: StageService
) -> None:
    x = pv(ca, "X")
    dmov: list[int] = []

    def on_dmov(sub: Any, response: Any) -> None:
        dmov.append(int(response.data[0]))

    subscription = pv(ca, "X.DMOV").subscribe()
    subscription.add_callback(on_dmov)  # held weakly by caproto: on_dmov stays referenced
    wait_until("the first DMOV monitor", lambda: dmov)
    x.write([START.x_um + 1.0], wait=True, timeout=10.0)  # put-callback: back once done
    assert value(ca, "X.DMOV") == 1
    wait_until("the monitor of DMOV's return to 1", lambda: dmov[-1] == 1)
    assert 0 in dmov  # it went 0 during the move
    rbv, rdbd = value(ca, "X.RBV"), value(ca, "X.RDBD")
    assert rdbd == pytest.approx(0.08)  # the controller's on-target tolerance in x
    assert abs(rbv - (START.x_um + 1.0)) <= rdbd
    assert at_start.console.snapshot().setpoint.x_um == pytest.approx(START.x_um + 1.0)
    assert value(ca, "Y") == pytest.approx(START.y_um)  # the other axes held
    assert value(ca, "X.LVIO") == 0
    assert value(ca, "X.MSTA") & (1 << 1)  # done
    wait_until("its first move taking control", lambda: text(ca, "CONTROL") == f"epics:{PREFIX}")


def test_gamma_moves_in_urad(ca: Context, at_start: StageService) -> None:
    pv(ca, "GAMMA").write([START.gamma_urad + 20.0], wait=True, timeout=10.0)
    assert abs(value(ca, "GAMMA.RBV") - (START.gamma_urad + 20.0)) <= value(ca, "GAMMA.RDBD")
    assert text(ca, "GAMMA.EGU") == "urad"
    assert text(ca, "X.EGU") == "um"


def test_an_unreachable_target_sets_lvio_and_leaves_dmov(
    ca: Context, at_start: StageService
) -> None:
    hlm = value(ca, "Y.HLM")
    pv(ca, "Y").write([hlm + 5.0], wait=True, timeout=10.0)
    assert value(ca, "Y.LVIO") == 1
    assert value(ca, "Y.DMOV") == 1
    assert value(ca, "Y") == pytest.approx(START.y_um)  # VAL kept its old value
    reason = text(ca, "REFUSAL")
    assert "unreachable" in reason
    assert "PZT" in reason
    assert at_start.console.snapshot().setpoint == START  # nothing moved
    events = [e for e in at_start.bus.since(0) if e.kind == "refused"]
    assert events
    assert events[-1].source == f"epics:{PREFIX}"
    pv(ca, "Y").write([START.y_um + 0.5], wait=True, timeout=10.0)
    assert value(ca, "Y.LVIO") == 0  # the next admitted move clears it


def test_limits_follow_the_other_axes(ca: Context, at_start: StageService) -> None:
    before = value(ca, "X.HLM"), value(ca, "X.LLM")
    assert before[0] > START.x_um > before[1]
    assert value(ca, "X.DHLM") == pytest.approx(before[0])
    pv(ca, "GAMMA").write([START.gamma_urad - 150.0], wait=True, timeout=10.0)

    def limits() -> tuple[float, float]:
        return value(ca, "X.HLM"), value(ca, "X.LLM")

    after = wait_until("X's limits moving with gamma", lambda: (h := limits()) != before and h)
    assert after[0] > START.x_um > after[1]


def test_stop_during_a_move_halts_it_and_clears_the_halt(
    ca: Context, at_start: StageService
) -> None:
    x, velo = pv(ca, "X"), pv(ca, "X.VELO")
    fast = value(ca, "X.VELO")
    velo.write([2.0], wait=True, timeout=5.0)  # 2 µm/s: a 2 µm move takes about 2 s
    try:
        wait_until("the controller's slower shaping", lambda: value(ca, "X.VELO") == 2.0)
        x.write([START.x_um - 2.0], wait=False)
        wait_until("DMOV 0", lambda: value(ca, "X.DMOV") == 0, 5.0)
        pv(ca, "X.STOP").write([1], wait=True, timeout=5.0)
    finally:
        velo.write([fast], wait=True, timeout=5.0)
    assert at_start.console.snapshot().setpoint.x_um > START.x_um - 1.0  # stopped half-way
    kinds = [(e.kind, e.source) for e in at_start.bus.since(0)]
    assert ("halt", f"epics:{PREFIX}") in kinds
    assert ("reset", f"epics:{PREFIX}") in kinds  # STOP clears its halt, as a record's STOP
    assert not at_start.console.snapshot().halted


def test_stop_while_nothing_moves_changes_nothing(ca: Context, at_start: StageService) -> None:
    seen = at_start.bus.last_seq
    pv(ca, "X.STOP").write([1], wait=True, timeout=5.0)
    assert not at_start.console.snapshot().halted
    assert [e.kind for e in at_start.bus.since(seen)] == []


def test_halt_latches_and_spmg_go_resumes(ca: Context, at_start: StageService) -> None:
    pv(ca, "HALT").write([1], wait=True, timeout=5.0)
    wait_until("the stage halted", lambda: at_start.console.snapshot().halted)
    wait_until("SPMG reading Stop", lambda: value(ca, "X.SPMG") == 0)
    pv(ca, "X").write([START.x_um + 0.3], wait=True, timeout=10.0)
    assert "halted" in text(ca, "REFUSAL")
    assert value(ca, "X.DMOV") == 1
    assert value(ca, "X.LVIO") == 0  # refused, not a limit
    halts = [e for e in at_start.bus.since(0) if e.kind == "halt"]
    assert halts[-1].source == f"epics:{PREFIX}"
    pv(ca, "X.SPMG").write([3], wait=True, timeout=5.0)  # Go
    wait_until("the stage resumed", lambda: not at_start.console.snapshot().halted)
    pv(ca, "X").write([START.x_um + 0.3], wait=True, timeout=10.0)
    assert value(ca, "X.RBV") == pytest.approx(START.x_um + 0.3, abs=value(ca, "X.RDBD"))


def test_another_operator_in_control_refuses_the_ioc(ca: Context, at_start: StageService) -> None:
    at_start.console.claim_control(TEST)
    try:
        pv(ca, "X").write([START.x_um + 0.2], wait=True, timeout=10.0)
        assert "in control" in text(ca, "REFUSAL")
        assert value(ca, "X") == pytest.approx(START.x_um)
        wait_until("CONTROL naming the holder", lambda: text(ca, "CONTROL") == TEST)
    finally:
        at_start.console.release_control(TEST)


def test_tweak_jogs_by_twv_and_the_loop_switches(ca: Context, at_start: StageService) -> None:
    pv(ca, "X.TWV").write([0.25], wait=True, timeout=5.0)
    pv(ca, "X.TWF").write([1], wait=True, timeout=5.0)
    target = START.x_um + 0.25
    wait_until("the tweak applied",
               lambda: abs(at_start.console.snapshot().setpoint.x_um - target) < 1e-9)  # fmt: skip
    pv(ca, "LOOP").write([0], wait=True, timeout=5.0)
    wait_until("open loop", lambda: at_start.console.snapshot().mode == "open")
    assert value(ca, "LOOP") == 0
    wait_until("MSTA's closed-loop bit off", lambda: not value(ca, "X.MSTA") & (1 << 5))


def test_side_pvs_show_the_stage(ca: Context, at_start: StageService, ioc: StageIoc) -> None:
    assert value(ca, "CONNECTED") == 1
    wait_until("on target", lambda: value(ca, "ON_TARGET") == 1)
    assert value(ca, "X:ON_TARGET") == 1
    assert value(ca, "X:COMMANDED") == pytest.approx(START.x_um)
    wait_until("the measured pose at the setpoint",
               lambda: abs(value(ca, "GAMMA:MEASURED") - START.gamma_urad) < 2.0)  # fmt: skip
    assert value(ca, "X.VELO") > 0
    assert value(ca, "X.VMAX") >= value(ca, "X.VELO")
