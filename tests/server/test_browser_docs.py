"""/docs and /redoc render in a real browser with the internet cut off (headless Chromium, see
test_browser.py): every request that is not to the server is aborted and recorded, Swagger UI
lists the API's operations (with its Authorize button, on a server with a token) and ReDoc
its sections. Only ReDoc's footer logo ("API docs by Redocly", an image on cdn.redoc.ly that
ReDoc itself links) is fetched from outside, and its loss only hides that logo.

Skipped without playwright and Chromium, unless ``TRACKDESIGNER_REQUIRE_BROWSER`` is set (CI)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from trackdesigner.server.api.settings import Settings

from .test_live import _serve

RENDER_TIMEOUT_MS = 120_000  # Swagger UI parses a 1.5 MB bundle on software rendering
REDOC_LOGO = "https://cdn.redoc.ly/redoc/logo-mini.svg"


def test_the_docs_render_offline(page: Any, tmp_path: Path) -> None:
    server, thread, port = _serve(Settings(data_dir=tmp_path / "data", live=False,
                                           token="browser-docs-token"))
    origin = f"http://127.0.0.1:{port}/"
    outside: list[str] = []

    def offline(route: Any) -> None:
        if route.request.url.startswith(origin):
            route.continue_()
        else:
            outside.append(route.request.url)
            route.abort()

    try:
        page.route("**/*", offline)
        page.goto(origin + "docs")
        page.wait_for_selector(".swagger-ui .opblock", timeout=RENDER_TIMEOUT_MS)
        page.wait_for_selector(".swagger-ui .btn.authorize", timeout=RENDER_TIMEOUT_MS)
        paths = page.locator(".swagger-ui .opblock-summary-path").all_inner_texts()
        assert "/health" in paths and "/tracks/{id}" in paths, paths
        assert page.locator(".swagger-ui .errors-wrapper").count() == 0
        assert outside == [], f"/docs reached outside the server: {outside}"

        page.goto(origin + "redoc")
        page.wait_for_selector("[data-section-id]", timeout=RENDER_TIMEOUT_MS)
        assert page.get_by_text("Download OpenAPI specification").count() >= 1
        assert set(outside) <= {REDOC_LOGO}, f"/redoc reached outside the server: {outside}"
    finally:
        server.should_exit = True
        thread.join(timeout=30)
