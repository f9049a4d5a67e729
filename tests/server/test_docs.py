"""/docs and /redoc work without the internet (issue 23): the pages load Swagger UI and ReDoc
from the server itself (the fastapi-offline package's files), never from a CDN, and the
assets stay open when the server has a token, as the pages are."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from trackdesigner.server.api.app import create_app
from trackdesigner.server.api.settings import Settings

TOKEN = "docs-token"
SCRIPT = re.compile(r"<script[^>]*\bsrc=[\"']([^\"']+)[\"']", re.IGNORECASE)
STYLESHEET = re.compile(r"<link[^>]*\brel=[\"']stylesheet[\"'][^>]*\bhref=[\"']([^\"']+)[\"']",
                        re.IGNORECASE)
ANY_LINK = re.compile(r"<link[^>]*\bhref=[\"']([^\"']+)[\"']", re.IGNORECASE)


@pytest.fixture(params=[None, TOKEN], ids=["open", "token"])
def docs_client(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(data_dir=tmp_path / "data", live=False, token=request.param)
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.mark.parametrize(("page", "scripts", "sheets"), [("/docs", 1, 1), ("/redoc", 1, 0)])
def test_the_docs_pages_load_their_assets_from_the_server(docs_client: TestClient, page: str,
                                                          scripts: int, sheets: int) -> None:
    r = docs_client.get(page)  # no Authorization header, with or without a token
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    js, css = SCRIPT.findall(r.text), STYLESHEET.findall(r.text)
    assert (len(js), len(css)) == (scripts, sheets), r.text
    for url in js + css + ANY_LINK.findall(r.text):  # the favicon too
        assert url.startswith("/docs-assets/"), f"{page} loads {url} from elsewhere"
    assert "cdn." not in r.text and "fonts.googleapis" not in r.text
    assert not re.search(r"(src|href)=[\"']https?://", r.text)
    for url, kind in [(u, "javascript") for u in js] + [(u, "css") for u in css]:
        asset = docs_client.get(url)
        assert asset.status_code == 200, url
        assert kind in asset.headers["content-type"], (url, asset.headers["content-type"])
        assert len(asset.content) > 10_000  # the real bundle, not an error page
    assert docs_client.get("/docs-assets/favicon.png").headers["content-type"] == "image/png"


def test_swagger_ui_is_pointed_at_the_schema(docs_client: TestClient) -> None:
    page = docs_client.get("/docs").text
    assert "url: '/openapi.json'" in page and "SwaggerUIBundle(" in page
    assert "/docs/oauth2-redirect" in page
    assert docs_client.get("/docs/oauth2-redirect").status_code == 200
    assert docs_client.get("/openapi.json").json()["info"]["title"] == "trackdesigner"


def test_a_root_path_prefixes_the_asset_urls(tmp_path: Path) -> None:
    """Behind a proxy at /api (``root_path``) the page asks for /api/docs-assets/..."""
    app = create_app(Settings(data_dir=tmp_path / "data", live=False))
    with TestClient(app, root_path="/api") as c:
        page = c.get("/docs").text
    assert "/api/docs-assets/swagger-ui-bundle.js" in page and "'/api/openapi.json'" in page


def test_the_token_still_guards_everything_else(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path / "data", live=False, token=TOKEN)
    with TestClient(create_app(settings)) as c:
        assert c.get("/tracks").status_code == 401
        assert c.get("/docs-assets/nope.js").status_code == 404  # open, but nothing there
        assert c.get("/docs-assetsX/swagger-ui.css").status_code == 401  # not below it
        # a dot-dot below the open folder is the static mount's (refused), never a route's
        sneaky = c.get("/docs-assets/%2e%2e/tracks")
        assert sneaky.status_code == 404 and "tracks" not in sneaky.text
        assert c.get("/tracks", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
