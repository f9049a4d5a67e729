"""Server fixtures: an app on a temporary data directory, with or without the live flight; a
headless Chromium page and a flying designer for the real-browser tests."""

from __future__ import annotations

import os
import shutil
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from trackdesigner.io.builtin import default_track
from trackdesigner.server.api.app import create_app
from trackdesigner.server.api.settings import Settings
from trackdesigner.server.designer import DESIGNER_THREADS, Designer

from .browser_support import (
    CHROMIUM,
    CHROMIUM_ARGS,
    TIMEOUT_MS,
    TIMEOUT_S,
    VIEWPORT,
    save_artefacts,
    unavailable,
)


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(data_dir=tmp_path / "data", live=False)


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    """A TestClient inside the app's lifespan (store, worker pool; no live flight thread)."""
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture
def live_client(tmp_path: Path) -> Iterator[TestClient]:
    """The same with the live flight running (real time)."""
    with TestClient(create_app(Settings(data_dir=tmp_path / "live", live=True))) as c:
        yield c


# -- the designer (tests/server/test_designer*.py; test_designer_panel.py has its own) --

@pytest.fixture
def designer() -> Iterator[Designer]:
    """Scene and planner only (no flight thread)."""
    d = Designer(default_track(), port=0, fly=False)
    d.start()
    yield d
    d.stop()


@pytest.fixture
def flying() -> Iterator[Designer]:
    """With the live flight."""
    d = Designer(default_track(), port=0)
    d.start()
    yield d
    d.stop()


# -- a real browser (tests/server/test_browser*.py) --

@pytest.fixture
def chromium() -> str:
    """The Chromium executable, once playwright is known to be importable (else skip/fail)."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        unavailable("the playwright Python package is not installed")
    exe = CHROMIUM if os.access(CHROMIUM, os.X_OK) else shutil.which("chromium")
    if exe is None:
        unavailable(f"no Chromium at {CHROMIUM} (nor `chromium` on PATH)")
    return exe


@contextmanager
def chromium_pages(exe: str, names: tuple[str, ...], request: pytest.FixtureRequest,
                   tmp_path: Path) -> Iterator[list[Any]]:
    """One headless Chromium per name (each its own window with focus, as two users' are),
    a 1280x800 page each, traced; on the test's failure the hook below saves their
    screenshots and traces in ``tmp_path / "browser"``."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browsers = []
        try:
            pages = []
            for _ in names:
                browsers.append(pw.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS,
                                                   headless=True, timeout=TIMEOUT_MS))
                context = browsers[-1].new_context(viewport=VIEWPORT)
                context.set_default_timeout(TIMEOUT_MS)
                context.tracing.start(snapshots=True)
                pages.append(context.new_page())
            request.node.browser_pages = list(zip(names, pages, strict=True))
            request.node.browser_artefacts = tmp_path / "browser"
            yield pages
        finally:
            request.node.browser_pages = []
            for browser in browsers:
                browser.close()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    """A failed browser test: its pages' screenshots and traces, named in the report."""
    outcome = yield
    report = outcome.get_result()  # type: ignore[attr-defined]
    pages = getattr(item, "browser_pages", None)
    if report.when == "call" and report.failed and pages:
        saved = save_artefacts(pages, item.browser_artefacts)  # type: ignore[attr-defined]
        report.sections.append(("browser artefacts", "\n".join(saved)))


@pytest.fixture
def page(chromium: str, request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Any]:
    """A headless Chromium page (1280x800), closed afterwards."""
    with chromium_pages(chromium, ("page",), request, tmp_path) as (pg,):
        yield pg


@pytest.fixture
def pages(chromium: str, request: pytest.FixtureRequest, tmp_path: Path
          ) -> Iterator[tuple[Any, Any]]:
    """Two headless Chromiums, a page each: two browsers of the designer."""
    with chromium_pages(chromium, ("a", "b"), request, tmp_path) as (a, b):
        yield a, b


@pytest.fixture
def live_designer() -> Iterator[Designer]:
    """The designer with its live flight (the default), stopped afterwards, no thread left."""
    d = Designer(default_track(), port=0)
    d.start()
    try:
        yield d
    finally:
        d.stop()
        deadline = time.monotonic() + TIMEOUT_S
        while time.monotonic() < deadline and any(
                t.name in DESIGNER_THREADS and t.is_alive() for t in threading.enumerate()):
            time.sleep(0.05)
        left = [t.name for t in threading.enumerate() if t.name in DESIGNER_THREADS]
        assert not left, f"designer threads still alive after stop(): {left}"
