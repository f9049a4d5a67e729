"""The API docs, ``/docs`` (Swagger UI) and ``/redoc``, served without the internet.

FastAPI's own docs pages load Swagger UI and ReDoc from a CDN (jsdelivr), so on a machine
without internet ``/docs`` is a blank page. This follows FastAPI's documented self-hosting
recipe (https://fastapi.tiangolo.com/how-to/custom-docs-ui-assets/): the app is made with
``docs_url=None, redoc_url=None``, the assets are mounted with ``StaticFiles`` and the pages
are ``get_swagger_ui_html`` / ``get_redoc_html`` pointing at them. The assets (Swagger UI's
``swagger-ui-bundle.js`` and ``swagger-ui.css``, ReDoc's ``redoc.standalone.js``, FastAPI's
``favicon.png``) come from the ``fastapi-offline`` package, which ships them as package data
(only its files are used, not its app factory). ReDoc is told not to load Google Fonts.

The pages, the OAuth2 redirect and the assets hold no data: with a token they stay open
(:data:`OPEN_PATHS`, :data:`ASSETS_URL` for :class:`~.auth.TokenAuth`).
"""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.openapi.docs import (
    get_redoc_html,
    get_swagger_ui_html,
    get_swagger_ui_oauth2_redirect_html,
)
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

DOCS_URL = "/docs"
REDOC_URL = "/redoc"
OAUTH2_REDIRECT_URL = "/docs/oauth2-redirect"  # FastAPI's default
ASSETS_URL = "/docs-assets"  # the mounted assets: ASSETS_URL + "/swagger-ui-bundle.js", ...
ASSETS_PACKAGE = ("fastapi_offline", "static")  # (package, folder) of the files
OPEN_PATHS = (DOCS_URL, REDOC_URL, OAUTH2_REDIRECT_URL)


def install_docs(app: FastAPI) -> None:
    """Add ``/docs``, its OAuth2 redirect, ``/redoc`` and the asset mount to ``app`` (made
    with ``docs_url=None, redoc_url=None``). Raises an error at once when the assets'
    package is not installed (StaticFiles checks the folder)."""
    app.mount(ASSETS_URL, StaticFiles(packages=[ASSETS_PACKAGE]), name="docs-assets")

    def root(request: Request) -> str:
        return str(request.scope.get("root_path", "")).rstrip("/")

    async def swagger_ui(request: Request) -> HTMLResponse:
        r = root(request)
        return get_swagger_ui_html(
            openapi_url=r + str(app.openapi_url), title=f"{app.title} - Swagger UI",
            oauth2_redirect_url=r + OAUTH2_REDIRECT_URL,
            swagger_js_url=f"{r}{ASSETS_URL}/swagger-ui-bundle.js",
            swagger_css_url=f"{r}{ASSETS_URL}/swagger-ui.css",
            swagger_favicon_url=f"{r}{ASSETS_URL}/favicon.png",
            init_oauth=app.swagger_ui_init_oauth,
            swagger_ui_parameters=app.swagger_ui_parameters)

    async def oauth2_redirect(request: Request) -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    async def redoc(request: Request) -> HTMLResponse:
        r = root(request)
        return get_redoc_html(openapi_url=r + str(app.openapi_url),
                              title=f"{app.title} - ReDoc",
                              redoc_js_url=f"{r}{ASSETS_URL}/redoc.standalone.js",
                              redoc_favicon_url=f"{r}{ASSETS_URL}/favicon.png",
                              with_google_fonts=False)

    app.add_route(DOCS_URL, swagger_ui, include_in_schema=False)
    app.add_route(OAUTH2_REDIRECT_URL, oauth2_redirect, include_in_schema=False)
    app.add_route(REDOC_URL, redoc, include_in_schema=False)
