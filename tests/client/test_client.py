"""The blocking client against a real console: every call, every refusal as its exception."""

from __future__ import annotations

import pytest

from server.client import (
    Client,
    DisconnectedError,
    InvalidRequestError,
    MoveTimeoutError,
    NotFoundError,
    RefusedError,
    UnauthorizedError,
)
from server.web_process.testing import free_port
from tests.client.conftest import TOKEN

TARGET = (2.0, -1.0, -300.0)


def test_move_with_wait_returns_the_state_on_target(client: Client) -> None:
    moved = client.move(*TARGET)
    assert moved.waited
    assert moved.state is not None
    assert moved.state.on_target
    assert moved.state.move_id == moved.move_id
    assert moved.setpoint.as_json() == {"x_um": 2.0, "y_um": -1.0, "gamma_urad": -300.0}
    measured = moved.state.measured
    assert measured is not None
    assert measured.x_um == pytest.approx(2.0, abs=0.5)  # open loop: strain gauges only
    assert measured.gamma_urad == pytest.approx(-300.0, abs=20.0)
    assert moved.state.true is not None  # the simulated stage reports its truth
    assert client.on_target()


def test_move_without_wait_answers_before_the_stage_settles(client: Client) -> None:
    moved = client.move(*TARGET, wait=False)
    assert not moved.waited
    assert moved.state is None
    assert moved.move_id >= 1


def test_unreachable_move_is_refused_with_its_violations(client: Client) -> None:
    with pytest.raises(RefusedError) as info:
        client.move(30.0, 0.0, -300.0)
    err = info.value
    assert err.status_code == 409
    assert err.error == "LimitError"
    assert "PZT2" in str(err)
    assert err.detail.startswith("unreachable pose: PZT2")
    assert {v.actuator for v in err.violations} == {1, 2, 3}
    pzt2 = next(v for v in err.violations if v.actuator == 2)
    assert pzt2.limit == "min"
    assert pzt2.required_um < pzt2.limit_um


def test_a_wait_shorter_than_the_settle_time_is_a_timeout(virtual_url: str) -> None:
    # on target needs the error inside tolerance for settle_s = 10 ms: 5 ms of loop time
    # can never do (on the wall clock a waiter woken late may find the stage settled)
    with Client(virtual_url) as c, pytest.raises(MoveTimeoutError) as info:
        c.move(4.0, 4.0, -300.0, timeout_s=0.005)
    assert isinstance(info.value, TimeoutError)
    assert info.value.status_code == 408
    assert "not on target" in str(info.value)


def test_halt_refuses_motion_until_reset(client: Client) -> None:
    assert client.halt().ok
    assert client.state().halted
    with pytest.raises(RefusedError, match="halted") as info:
        client.move(*TARGET)
    assert info.value.error == "FaultError"
    assert info.value.violations == ()
    assert client.reset().ok
    assert client.move(*TARGET).state is not None


def test_jogs_add_up_on_the_setpoint(client: Client) -> None:
    client.move(*TARGET)
    client.jog("x", 0.5)
    jogged = client.jog("x", 0.25)
    assert jogged.setpoint.x_um == pytest.approx(2.75)
    assert client.jog("gamma", -10.0).setpoint.gamma_urad == pytest.approx(-310.0)


def test_check_names_the_limiting_actuator_and_moves_nothing(client: Client) -> None:
    before = client.state().move_id
    result = client.check(30.0, 0.0, -300.0)
    assert not result.reachable
    assert result.limiting is not None
    assert result.limiting.actuator == 2
    assert len(result.targets_um) == 3
    assert client.check(*TARGET).reachable
    assert client.state().move_id == before


def test_loop_mode_switches(client: Client) -> None:
    assert client.set_loop("closed").ok
    assert client.state().loop == "closed"
    moved = client.move(*TARGET)
    assert moved.state is not None
    assert moved.state.loop == "closed"
    client.set_loop("open")
    assert client.state().loop == "open"


def test_bad_arguments_are_refused_before_sending(client: Client) -> None:
    with pytest.raises(ValueError, match="finite"):
        client.move(float("nan"), 0.0, -300.0)
    with pytest.raises(ValueError, match="axis"):
        client.jog("z", 1.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="mode"):
        client.set_loop("half")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="timeout_s"):
        client.move(*TARGET, timeout_s=61.0)


def test_what_the_server_rejects_is_an_invalid_request(client: Client) -> None:
    with pytest.raises(InvalidRequestError) as info:
        client.move(5000.0, 0.0, -300.0)  # beyond the schema's sanity bound: 422, not 409
    assert info.value.status_code == 422
    assert info.value.reasons


def test_runs_are_objects(client: Client) -> None:
    started = client.start_run(n=2, seed=1, loop="open")
    assert started.n == 2
    assert started.loop == "open"
    run = client.wait_run(started.id, timeout_s=60.0)
    assert run.status == "completed"
    assert [p.idx for p in run.points] == [0, 1]
    assert all(p.loop == "open" for p in run.points)
    assert run.mean_abs_error is not None
    assert set(run.mean_abs_error) == {"open"}
    assert run.paper_mean_abs_error is not None
    assert run.paper_mean_abs_error["open"].x_um == pytest.approx(0.15)
    assert [r.id for r in client.runs()] == [started.id]
    assert len(client.run_csv(started.id).splitlines()) == 3
    assert not client.cancel_run(started.id).ok
    with pytest.raises(NotFoundError):
        client.run(started.id + 1)


def test_no_console_is_disconnected() -> None:
    with Client(f"http://127.0.0.1:{free_port()}", timeout_s=2.0) as c:
        with pytest.raises(DisconnectedError) as info:
            c.state()
        assert isinstance(info.value, ConnectionError)
        assert info.value.status_code is None


def test_the_token_comes_from_the_environment(
    token_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("MICROSTAGE_TOKEN", raising=False)
    with Client(token_url) as anonymous, pytest.raises(UnauthorizedError):
        anonymous.state()
    wrong = Client(token_url, token="wrong-token-wrong-token")
    with wrong, pytest.raises(UnauthorizedError):
        wrong.health()
    monkeypatch.setenv("MICROSTAGE_TOKEN", TOKEN)
    with Client(token_url) as c:
        assert c.health().status == "ok"
        with c.stream() as states:
            assert states.recv(timeout_s=5.0).connected
