"""``/health`` and the index page: both open even when the server has a token (the page holds
no data; its script sends the token it finds in the page's ``?token=`` to the API)."""

from __future__ import annotations

from importlib import resources

from fastapi import APIRouter
from fastapi.responses import HTMLResponse

from trackdesigner import __version__
from trackdesigner.server.api.deps import SettingsDep

router = APIRouter(tags=["meta"])


@router.get("/health")
def health() -> dict[str, str]:
    """Liveness: ``{"status": "ok", "version"}``."""
    return {"status": "ok", "version": __version__}


@router.get("/", response_class=HTMLResponse, include_in_schema=False)
def index(settings: SettingsDep) -> HTMLResponse:
    """The small index page: links to the designer (when it runs) and the API docs, and the
    stored tracks (the page reads them through the API)."""
    page = resources.files("trackdesigner").joinpath("static", "index.html").read_text("utf-8")
    designer = (f'<a href="{settings.designer_url}">3D designer</a>' if settings.designer_url
                else "3D designer: not running (headless mode)")
    return HTMLResponse(page.replace("{{designer}}", designer))
