"""What the real-browser tests share: Debian's Chromium and its flags, the page size, the
timeout, and the rule for a missing browser (skip, or fail where TRACKDESIGNER_REQUIRE_BROWSER
is set, as in CI)."""

from __future__ import annotations

import os

import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--enable-unsafe-swiftshader",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run"]
VIEWPORT = {"width": 1280, "height": 800}
REQUIRE_ENV = "TRACKDESIGNER_REQUIRE_BROWSER"
TIMEOUT_S = 20.0  # generous: 2 cores, software WebGL, other test runs in parallel


def require_browser() -> bool:
    return os.environ.get(REQUIRE_ENV, "") not in ("", "0")


def unavailable(reason: str) -> None:
    """Skip, or fail when the environment demands the browser test (CI)."""
    if require_browser():
        pytest.fail(f"{reason}, but {REQUIRE_ENV} is set: the browser test must run here "
                    f"(install it: apt-get install chromium; pip install -e '.[test]')",
                    pytrace=False)
    pytest.skip(f"{reason} (set {REQUIRE_ENV}=1 to make this a failure)")
