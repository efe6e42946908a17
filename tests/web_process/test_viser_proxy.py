"""The /viser/ proxy on a real uvicorn: the client page, the websocket with its
subprotocol, and the token guarding both."""

from __future__ import annotations

import gzip
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import viser
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from server.common.settings import Settings
from server.in_process import create_app
from server.web_process.security.tokens import cookie_name
from server.web_process.testing import serve_in_thread

SUBPROTOCOL = f"viser-v{viser.__version__}"
TOKEN = "proxy-test-token"


def _settings(tmp_path: Path, **overrides: object) -> Settings:
    return Settings(data_dir=tmp_path, **overrides)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    app = create_app(_settings(tmp_path_factory.mktemp("proxy")))
    with serve_in_thread(app) as url:
        yield url


@pytest.fixture(scope="module")
def guarded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    app = create_app(_settings(tmp_path_factory.mktemp("guarded"), token=TOKEN))
    with serve_in_thread(app) as url:
        yield url


def _ws_url(http_url: str, query: str = "") -> str:
    return http_url.replace("http://", "ws://") + "/viser" + query


def test_client_page_is_served(live: str) -> None:
    r = httpx.get(f"{live}/viser/", headers={"accept-encoding": "identity"})
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/html")
    assert "<title>Viser</title>" in r.text
    assert int(r.headers["content-length"]) == len(r.content)


def test_gzip_passes_through_untouched(live: str) -> None:
    with httpx.Client() as c:
        r = c.get(f"{live}/viser/", headers={"accept-encoding": "gzip"})
        plain = c.get(f"{live}/viser/", headers={"accept-encoding": "identity"})
    assert r.headers["content-encoding"] == "gzip"
    assert plain.headers.get("content-encoding", "identity") == "identity"
    assert r.content == plain.content  # httpx decoded the gzip body to the same page
    assert len(gzip.compress(plain.content)) < len(plain.content)


def test_bare_path_redirects_to_the_directory(live: str) -> None:
    r = httpx.get(f"{live}/viser?x=1", follow_redirects=False)
    assert r.status_code == 307
    assert r.headers["location"] == "/viser/?x=1"


def test_unknown_file_is_404_from_viser(live: str) -> None:
    assert httpx.get(f"{live}/viser/no-such-file.js").status_code == 404


def test_websocket_keeps_the_subprotocol_and_streams_the_scene(live: str) -> None:
    with connect(_ws_url(live), subprotocols=[SUBPROTOCOL], open_timeout=10) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        first = ws.recv(timeout=10)
    assert isinstance(first, bytes)  # msgpack scene messages
    assert len(first) > 0


def test_websocket_without_the_viser_subprotocol_gets_none(live: str) -> None:
    with connect(_ws_url(live), subprotocols=["chat"], open_timeout=10) as ws:
        assert ws.subprotocol is None


def test_token_guards_page_and_websocket(guarded: str) -> None:
    assert httpx.get(f"{guarded}/viser/").status_code == 401
    assert httpx.get(f"{guarded}/viser/?token=wrong").status_code == 401
    ok = httpx.get(
        f"{guarded}/viser/?token={TOKEN}",
        headers={"accept-encoding": "identity"},
        follow_redirects=True,
    )
    assert ok.status_code == 200
    assert ok.url.query == b""  # redirected to the clean URL, the cookie set
    assert "<title>Viser</title>" in ok.text
    # Refused at the handshake, before viser sees it.
    with pytest.raises(InvalidStatus), connect(_ws_url(guarded), subprotocols=[SUBPROTOCOL]):
        pass
    cookie = {"Cookie": f"{cookie_name(8000)}={TOKEN}"}
    with connect(
        _ws_url(guarded),
        subprotocols=[SUBPROTOCOL],
        additional_headers=cookie,
        open_timeout=10,
    ) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        assert isinstance(ws.recv(timeout=10), bytes)


def test_view_off_answers_503(tmp_path: Path) -> None:
    app = create_app(_settings(tmp_path, view3d=False))
    with serve_in_thread(app) as url:
        r = httpx.get(f"{url}/viser/")
    assert r.status_code == 503
    assert "3D view" in r.json()["detail"]


def test_a_pages_keyed_view_loads_through_the_proxy(live: str) -> None:
    """/viser/v/<key>/ serves the same client and its websocket the same scene (that the key
    reaches the viewer is end to end in tests/web: viser registers only a real client)."""
    page = httpx.get(f"{live}/viser/v/abcdefgh12/", headers={"accept-encoding": "identity"})
    assert page.status_code == 200
    assert "<title>Viser</title>" in page.text
    url = live.replace("http://", "ws://") + "/viser/v/abcdefgh12"
    with connect(url, subprotocols=[SUBPROTOCOL], open_timeout=10) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        assert isinstance(ws.recv(timeout=10), bytes)
    assert httpx.get(f"{live}/api/view/abcdefgh12").status_code == 404  # no viewer now
    bad = live.replace("http://", "ws://") + "/viser/v/bad!key"
    with pytest.raises(Exception):  # noqa: B017,PT011 - closed before accept: a refused handshake
        connect(bad, subprotocols=[SUBPROTOCOL], open_timeout=10).recv(timeout=5)
