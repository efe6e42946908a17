"""``/docs`` works offline: Swagger UI's page and assets come from this server, not a CDN."""

from __future__ import annotations

import re
from pathlib import Path

from fastapi.testclient import TestClient
from pydantic import SecretStr

from server.common.settings import Settings
from server.in_process import create_app


def test_docs_page_references_only_local_assets(client: TestClient) -> None:
    page = client.get("/docs")
    assert page.status_code == 200
    urls = re.findall(r"""(?:src|href)=["']([^"']+)["']""", page.text)
    urls += re.findall(r"""url:\s*['"]([^'"]+)['"]""", page.text)
    assert urls, page.text
    assert all(u.startswith("/") and not u.startswith("//") for u in urls), urls
    assert "/openapi.json" in page.text
    for url in urls:
        if url.startswith("/docs-assets/"):
            asset = client.get(url)
            assert asset.status_code == 200, url
            assert asset.content, url


def test_redoc_is_not_served_from_a_cdn(client: TestClient) -> None:
    assert client.get("/redoc").status_code == 404


def test_docs_assets_need_the_token(tmp_path: Path) -> None:
    settings = Settings(clock="virtual", data_dir=tmp_path, view3d=False, token=SecretStr("s3cret"))
    app = create_app(settings)
    with TestClient(app) as c:
        assert c.get("/docs-assets/swagger-ui.css").status_code == 401
        ok = c.get("/docs-assets/swagger-ui.css", headers={"Authorization": "Bearer s3cret"})
        assert ok.status_code == 200
