"""Each attack on the HTTP side, refused, while the console's page and a plain
script keep working: DNS rebinding (Host), CSRF (Origin, Sec-Fetch-Site, content type),
cross-site websockets, framing (CSP), and tokens (cookie scope, access log)."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from pydantic import SecretStr
from starlette.websockets import WebSocketDisconnect

from server.common.settings import Settings
from server.in_process import create_app
from server.stage_process.console import StageConsole
from server.web_process.security.logscrub import TokenScrubber, scrub
from server.web_process.security.origin import HostPolicy, same_origin, split_host
from server.web_process.security.tokens import cookie_name

OWN = "http://testserver"
EVIL = "http://evil.example"
POSE = {"x_um": 2.0, "y_um": 1.0, "gamma_urad": -300.0}
MUTATIONS = [
    ("POST", "/api/halt", None),
    ("POST", "/api/reset", None),
    ("POST", "/api/move", POSE),
    ("POST", "/api/jog", {"axis": "x", "step": 1.0}),
    ("PUT", "/api/loop", {"mode": "open"}),
    ("POST", "/api/runs", {"n": 1, "loop": "open"}),
    ("POST", "/api/runs/1/cancel", None),
]


def _settings(tmp_path: Path, **kw: object) -> Settings:
    return Settings(clock="virtual", data_dir=tmp_path, view3d=False, **kw)  # type: ignore[arg-type]


# --- Host allowlist: DNS rebinding ---------------------------------------------------


@pytest.mark.parametrize(
    ("header", "name"),
    [("localhost:8000", "localhost"), ("[::1]:8000", "::1"), ("::1", "::1"),
     ("Lab-PC", "lab-pc"), ("127.0.0.1", "127.0.0.1")],
)  # fmt: skip
def test_host_header_names(header: str, name: str) -> None:
    assert split_host(header) == name


def test_host_policy_loopback_bind() -> None:
    policy = HostPolicy("127.0.0.1", ["lab-pc.example"])
    for ok in ("127.0.0.1:8000", "localhost", "[::1]:8000", "lab-pc.example:8000", "a.localhost"):
        assert policy.allows(ok), ok
    for bad in ("evil.example", "evil.example:8000", "127.0.0.1.evil.example", "", None,
                "192.168.1.7", "lab-pc"):  # fmt: skip
        assert not policy.allows(bad), bad


def test_host_policy_wildcard_bind_takes_ip_literals_not_names() -> None:
    policy = HostPolicy("0.0.0.0")
    assert policy.allows("192.168.1.7:8000")
    assert policy.allows("[fe80::1]:8000")
    assert not policy.allows("evil.example")
    assert HostPolicy("192.168.1.7").allows("192.168.1.7:8000")


def test_rebinding_host_is_refused_while_own_names_work(
    client: TestClient, loop: StageConsole
) -> None:
    evil = {"host": "evil.example:8000"}
    for method, path, body in [("GET", "/api/state", None), ("GET", "/api/runs", None),
                               *MUTATIONS]:  # fmt: skip
        r = client.request(method, path, json=body, headers=evil)
        assert r.status_code == 403, (method, path)
        assert "Host" in r.json()["detail"]
    loop.advance(0.01)
    assert not loop.snapshot().halted
    with pytest.raises(WebSocketDisconnect) as info, client.websocket_connect("/ws", headers=evil):
        pass
    assert info.value.code == 1008
    for own in ("127.0.0.1:8000", "localhost:8000", "testserver"):
        assert client.get("/api/state", headers={"host": own}).is_success


def test_allowed_host_setting_is_served(tmp_path: Path) -> None:
    app = create_app(_settings(tmp_path, allowed_hosts=("lab-pc.example",)))
    with TestClient(app) as c:
        assert c.get("/api/health", headers={"host": "lab-pc.example:8000"}).is_success
        assert c.get("/api/health", headers={"host": "other.example"}).status_code == 403


# --- CSRF: Origin and Sec-Fetch-Site on every state change ---------------------------


@pytest.mark.parametrize(("method", "path", "body"), MUTATIONS)
@pytest.mark.parametrize(
    "headers",
    [{"origin": EVIL}, {"origin": "null"}, {"origin": "http://testserver:8001"},
     {"origin": "https://testserver"}, {"sec-fetch-site": "cross-site"},
     {"sec-fetch-site": "same-site", "origin": "http://testserver:8001"},
     {"sec-fetch-site": "same-site"}],
)  # fmt: skip
def test_cross_origin_state_changes_are_refused(
    client: TestClient,
    loop: StageConsole,
    method: str,
    path: str,
    body: dict[str, object] | None,
    headers: dict[str, str],
) -> None:
    mode = loop.snapshot().mode
    r = client.request(method, path, json=body, headers=headers)
    assert r.status_code == 403
    assert r.json()["error"] == "Forbidden"
    loop.advance(0.01)  # anything queued would be applied now
    snap = loop.snapshot()
    assert not snap.halted
    assert snap.setpoint == (0.0, 0.0, 0.0)
    assert snap.mode == mode
    assert client.get("/api/runs").json() == []


def test_form_post_from_another_site_is_refused(client: TestClient, loop: StageConsole) -> None:
    """What an HTML form on any site sends: urlencoded body, the attacker's Origin."""
    form = {"content-type": "application/x-www-form-urlencoded", "origin": EVIL}
    for path in ("/api/halt", "/api/reset"):
        assert client.post(path, content=b"x=1", headers=form).status_code == 403
    loop.advance(0.01)
    assert not loop.snapshot().halted


def test_own_page_and_plain_script_still_change_state(
    client: TestClient, loop: StageConsole
) -> None:
    page = {"origin": OWN, "sec-fetch-site": "same-origin"}
    assert client.post("/api/move", json=POSE, headers=page).is_success
    assert client.put("/api/loop", json={"mode": "closed"}, headers=page).is_success
    loop.advance(0.01)
    assert loop.snapshot().mode == "closed"
    assert client.post("/api/halt").is_success  # a script: neither header
    loop.advance(0.01)
    assert loop.snapshot().halted
    assert client.post("/api/reset", headers={"sec-fetch-site": "none"}).is_success


def test_reads_from_anywhere_stay_readable_only_by_same_origin_rules(client: TestClient) -> None:
    """A cross-site GET is not a state change: the browser's same-origin policy hides the
    answer (no CORS headers are ever sent), so it is served."""
    r = client.get("/api/state", headers={"origin": EVIL})
    assert r.is_success
    assert "access-control-allow-origin" not in r.headers


@pytest.mark.parametrize("content_type", ["text/plain", None])
def test_json_without_a_json_content_type_is_not_parsed(
    client: TestClient, loop: StageConsole, content_type: str | None
) -> None:
    """A form or ``fetch(no-cors)`` can send JSON-looking text/plain without a preflight."""
    headers = {} if content_type is None else {"content-type": content_type}
    body = b'{"x_um": 2.0, "y_um": 1.0, "gamma_urad": -300.0}'
    r = client.post("/api/move", content=body, headers=headers)
    assert r.status_code == 422
    loop.advance(0.01)
    assert loop.snapshot().setpoint == (0.0, 0.0, 0.0)
    json_ok = client.post("/api/move", content=body, headers={"content-type": "application/json"})
    assert json_ok.is_success


# --- websockets ---------------------------------------------------------------------


@pytest.mark.parametrize("origin", [EVIL, "null", "http://testserver:8001"])
def test_cross_site_websocket_is_refused(client: TestClient, origin: str) -> None:
    with (
        pytest.raises(WebSocketDisconnect) as info,
        client.websocket_connect("/ws", headers={"origin": origin}),
    ):
        pass
    assert info.value.code == 1008


def test_own_page_and_script_websockets_stream(client: TestClient) -> None:
    with client.websocket_connect("/ws", headers={"origin": OWN}) as ws:
        assert ws.receive_json()["type"] == "state"
    with client.websocket_connect("/ws") as ws:
        assert ws.receive_json()["type"] == "state"


def test_same_origin_compares_scheme_host_and_port() -> None:
    assert same_origin("http://127.0.0.1:8000", "http", "127.0.0.1:8000")
    assert same_origin("http://127.0.0.1:8000", "ws", "127.0.0.1:8000")
    assert same_origin("http://localhost", "http", "localhost:80")
    assert not same_origin("http://127.0.0.1:8001", "http", "127.0.0.1:8000")
    assert not same_origin("http://localhost:8000", "http", "127.0.0.1:8000")
    assert not same_origin("https://127.0.0.1:8000", "http", "127.0.0.1:8000")
    assert not same_origin("http://127.0.0.1:x", "http", "127.0.0.1:8000")


# --- framing and headers ------------------------------------------------------------


@pytest.mark.parametrize("path", ["/", "/api/state", "/docs", "/api/nothing"])
def test_every_answer_forbids_framing_by_other_sites(client: TestClient, path: str) -> None:
    r = client.get(path)
    assert r.headers["content-security-policy"] == "frame-ancestors 'self'"
    assert r.headers["x-content-type-options"] == "nosniff"
    refused = client.post("/api/halt", headers={"origin": EVIL})
    assert refused.headers["content-security-policy"] == "frame-ancestors 'self'"


# --- tokens: cookie scope and logs ---------------------------------------------------


def test_cookie_of_another_port_is_not_a_token(tmp_path: Path) -> None:
    token = "a-token-for-port-8000"
    app = create_app(_settings(tmp_path, host="0.0.0.0", token=SecretStr(token)))
    with TestClient(app, base_url="http://127.0.0.1:8000") as c:
        c.cookies.set(cookie_name(8001), token)
        assert c.get("/api/state").status_code == 401
        c.cookies.set(cookie_name(8000), token)
        assert c.get("/api/state").is_success


def test_tokens_are_scrubbed_from_log_lines() -> None:
    line = '127.0.0.1:5 - "GET /?token=abcDEF-123_x&view=3d HTTP/1.1" 303'
    assert scrub(line) == '127.0.0.1:5 - "GET /?token=[secret]&view=3d HTTP/1.1" 303'
    assert scrub("Authorization: Bearer abc.def-1") == "Authorization: Bearer [secret]"
    record = logging.LogRecord(
        "uvicorn.access", logging.INFO, __file__, 1, '%s - "%s %s"',
        ("127.0.0.1:5", "GET", "/ws?token=s3cr3t-value"), None,
    )  # fmt: skip
    assert TokenScrubber().filter(record)
    assert "s3cr3t" not in record.getMessage()
    assert "token=[secret]" in record.getMessage()
