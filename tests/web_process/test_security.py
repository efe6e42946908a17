"""Access token: required off loopback (generated when missing), checked on REST, WS and pages."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from pydantic import SecretStr
from starlette.websockets import WebSocketDisconnect

from server.common.settings import Settings, is_loopback
from server.in_process import create_app
from server.web_process.security.tokens import TokenError, cookie_name, ensure_token, url_with_token


def _settings(tmp_path: Path, **kw: object) -> Settings:
    return Settings(clock="virtual", data_dir=tmp_path, view3d=False, **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("host", "loopback"),
    [("127.0.0.1", True), ("localhost", True), ("::1", True), ("127.0.0.2", True),
     ("0.0.0.0", False), ("::", False), ("192.168.1.7", False), ("lab-pc", False)],
)  # fmt: skip
def test_loopback_detection(host: str, loopback: bool) -> None:
    assert is_loopback(host) is loopback


def test_token_generated_only_off_loopback(tmp_path: Path) -> None:
    assert ensure_token(_settings(tmp_path)).token is None
    exposed = ensure_token(_settings(tmp_path, host="0.0.0.0"))
    assert exposed.token is not None
    token = exposed.token_value()
    assert token is not None
    assert len(token) >= 24
    assert ensure_token(_settings(tmp_path, host="0.0.0.0")).token_value() != token  # random
    assert url_with_token(exposed) == f"http://127.0.0.1:8000/?token={token}"
    given = _settings(tmp_path, host="0.0.0.0", token=SecretStr("s3cret-of-16-chars"))
    assert ensure_token(given).token_value() == "s3cret-of-16-chars"


@pytest.mark.parametrize("token", ["", "   ", "short-token-15c"])
def test_empty_or_short_token_off_loopback_is_refused(tmp_path: Path, token: str) -> None:
    exposed = _settings(tmp_path, host="0.0.0.0", token=SecretStr(token))
    with pytest.raises(TokenError, match="at least 16 characters"):
        ensure_token(exposed)
    with pytest.raises(TokenError):
        create_app(exposed)


def test_empty_token_on_loopback_means_none(tmp_path: Path) -> None:
    assert ensure_token(_settings(tmp_path, token=SecretStr(""))).token is None


@pytest.fixture
def guarded(tmp_path: Path) -> tuple[TestClient, str]:
    app = create_app(_settings(tmp_path, host="0.0.0.0"))
    token = app.state.settings.token_value()
    return TestClient(app), token


@pytest.mark.parametrize(
    ("method", "path"),
    [("GET", "/api/health"), ("GET", "/api/state"), ("POST", "/api/halt"), ("GET", "/"),
     ("GET", "/docs"), ("GET", "/openapi.json"), ("GET", "/viser/"), ("GET", "/nothing")],
)  # fmt: skip
def test_requests_without_the_token_are_refused(
    guarded: tuple[TestClient, str], method: str, path: str
) -> None:
    client, _ = guarded
    with client:
        r = client.request(method, path)
        assert r.status_code == 401
        assert r.headers["www-authenticate"] == "Bearer"
        wrong = client.request(method, path, headers={"Authorization": "Bearer nope"})
        assert wrong.status_code == 401


def test_bearer_query_and_cookie_are_accepted(guarded: tuple[TestClient, str]) -> None:
    client, token = guarded
    with client:
        assert client.get("/api/health", headers={"Authorization": f"Bearer {token}"}).is_success
        first = client.get("/", params={"token": token, "view": "3d"}, follow_redirects=False)
        assert first.status_code == 303  # to the clean URL: the token leaves the address bar
        assert first.headers["location"] == "/?view=3d"
        assert cookie_name(8000) + "=" in first.headers["set-cookie"]
        assert "HttpOnly" in first.headers["set-cookie"]
        assert "SameSite=Strict" in first.headers["set-cookie"]
        assert client.get(first.headers["location"]).is_success
        assert client.get("/api/state").is_success  # the cookie now carries it
        client.cookies.clear()
        assert client.get("/api/state").status_code == 401


def test_websocket_needs_the_token(guarded: tuple[TestClient, str]) -> None:
    client, token = guarded
    with client:
        with pytest.raises(WebSocketDisconnect) as info, client.websocket_connect("/ws"):
            pass
        assert info.value.code == 1008
        with client.websocket_connect(f"/ws?token={token}") as ws:
            assert ws.receive_json()["type"] == "state"


def test_loopback_without_token_is_open(client: TestClient) -> None:
    assert client.get("/api/health").is_success
    assert "set-cookie" not in client.get("/", params={"token": "anything"}).headers


def test_a_percent_encoded_token_name_is_no_token_and_is_never_logged(
    guarded: tuple[TestClient, str], caplog: pytest.LogCaptureFixture
) -> None:
    import logging

    from server.web_process.security import logscrub

    client, token = guarded
    caplog.set_level(logging.INFO)
    logscrub.install()  # on the root logger's handlers (caplog's now), as the app does at start
    with client:
        assert client.get(f"/api/state?tok%65n={token}").status_code == 401  # not a token
        assert client.get(f"/api/state;token={token}").status_code == 401
        assert client.get(f"/api/state?token={token}").status_code == 200  # the one name
    assert token not in caplog.text
    assert "[secret]" in caplog.text  # the refusals were logged, their paths scrubbed
