"""What the real-browser tests share: Debian's Chromium and its flags, the page size, the one
timeout, the rule for a missing browser (skip, or fail where TRACKDESIGNER_REQUIRE_BROWSER is
set, as in CI), and the waits: every wait is for a state (the server's view of a browser, the
planner idle, a DOM element visible and still), never for a fixed time.

On a failure the conftest's hook saves each page's screenshot and Playwright trace under the
test's ``tmp_path`` and names them in the report (``playwright show-trace <zip>``)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--enable-unsafe-swiftshader",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run"]
VIEWPORT = {"width": 1280, "height": 800}
REQUIRE_ENV = "TRACKDESIGNER_REQUIRE_BROWSER"
TIMEOUT_S = 150.0  # per wait, for a state: a 2-core machine busy with other work, software
# WebGL (a page load alone took > 20 s there); a passing wait returns as soon as it holds
TIMEOUT_MS = TIMEOUT_S * 1000.0  # the same, for Playwright (its default timeout too)
POLL_S = 0.05  # how often a server-side condition is looked at
STILL_FRAMES = 2  # a DOM element is still once its box is the same for this many frames
# (Playwright's own "stable"; a frame of the page can take seconds on a busy machine)


def require_browser() -> bool:
    return os.environ.get(REQUIRE_ENV, "") not in ("", "0")


def unavailable(reason: str) -> None:
    """Skip, or fail when the environment demands the browser test (CI)."""
    if require_browser():
        pytest.fail(f"{reason}, but {REQUIRE_ENV} is set: the browser test must run here "
                    f"(install it: apt-get install chromium; pip install -e '.[test]')",
                    pytrace=False)
    pytest.skip(f"{reason} (set {REQUIRE_ENV}=1 to make this a failure)")


def wait_for(cond: Callable[[], Any], what: str, timeout_s: float = TIMEOUT_S,
             detail: Callable[[], object] | None = None) -> Any:
    """Poll ``cond`` until it returns something truthy or an array (returned); fail after
    ``timeout_s`` naming ``what`` (and ``detail()``, e.g. the last value seen)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = cond()
        if isinstance(value, np.ndarray) or value:
            return value
        if time.monotonic() > deadline:
            extra = f" ({detail()})" if detail is not None else ""
            pytest.fail(f"timed out after {timeout_s:.0f} s waiting for {what}{extra}")
        time.sleep(POLL_S)


def next_frames(page: Any, n: int = 3) -> None:
    """Let the page render ``n`` more animation frames."""
    for _ in range(n):
        page.evaluate("() => new Promise(r => requestAnimationFrame(() => r(null)))")


# in the page: resolve with the element's box once it is the same for `frames` animation
# frames in a row (a panel folding or a dropdown opening animates its content); reject after
# `ms` milliseconds
_STILL_JS = """(e, [frames, ms]) => new Promise((resolve, reject) => {
  const t0 = performance.now();
  let last = null, same = 0;
  const step = () => {
    const r = e.getBoundingClientRect();
    const box = [r.x, r.y, r.width, r.height].join(",");
    same = (box === last && r.width > 0 && r.height > 0) ? same + 1 : 0;
    last = box;
    if (same >= frames) resolve(r.toJSON());
    else if (performance.now() - t0 > ms) reject(new Error("still moving (x,y,w,h): " + box));
    else requestAnimationFrame(step);
  };
  requestAnimationFrame(step);
})"""


def still(locator: Any) -> dict[str, float]:
    """Wait until ``locator`` is visible and does not move (its animation ended); its box
    (page pixels: x, y, width, height, ...)."""
    locator.wait_for(state="visible", timeout=TIMEOUT_MS)
    return dict(locator.evaluate(_STILL_JS, [STILL_FRAMES, TIMEOUT_MS], timeout=TIMEOUT_MS))


def click(locator: Any) -> None:
    """Click ``locator`` with the mouse once it is visible, still (its box the same for two
    animation frames: a folding panel or an opening dropdown has ended its animation),
    enabled and not covered: Playwright's actionability checks, which scroll it into view,
    given the generous timeout (its default is 30 s, too short on a busy machine)."""
    locator.click(timeout=TIMEOUT_MS)


def save_artefacts(pages: list[tuple[str, Any]], out: Path) -> list[str]:
    """Each page's screenshot and Playwright trace in ``out``; what was saved (or why not)."""
    out.mkdir(parents=True, exist_ok=True)
    saved = []
    for name, page in pages:
        for what, path, save in (
                ("screenshot", out / f"{name}.png",
                 lambda p, pg=page: pg.screenshot(path=str(p), timeout=30_000)),
                ("trace", out / f"{name}-trace.zip",
                 lambda p, pg=page: pg.context.tracing.stop(path=str(p)))):
            try:
                save(path)
                saved.append(f"{name} {what}: {path}")
            except Exception as exc:  # the page crashed or hangs: say so, keep the report
                saved.append(f"{name} {what} not saved: {type(exc).__name__}: {exc}")
    return saved


# -- the designer's page --

def connect(page: Any, d: Any) -> Any:
    """Open the designer ``d`` in ``page``; the page's viser client, once the server has it
    and the browser's own view, and the page shows the canvas."""
    assert d.server is not None
    before = set(d.server.get_clients())
    page.goto(f"http://127.0.0.1:{d.port}/", timeout=TIMEOUT_MS)
    new = wait_for(lambda: set(d.server.get_clients()) - before, "the page to connect")
    client = d.server.get_clients()[min(new)]
    wait_for(lambda: d.view(client.client_id), "the designer to build the browser's own view")
    page.locator("canvas").first.wait_for(state="visible", timeout=TIMEOUT_MS)
    return client


def panel_left(page: Any) -> float:
    """The page x of the control panel's left edge (viser's panel, right of the canvas; its
    title bar says "Connected"), once the panel stands still."""
    header = page.get_by_text("Connected", exact=True).first
    still(header)
    rect = header.evaluate(
        "e => e.closest('.mantine-Paper-root').getBoundingClientRect().toJSON()")
    return float(rect["left"])


def pick(page: Any, label: str, option: str) -> None:
    """Choose ``option`` in the panel's dropdown ``label`` with the mouse."""
    click(page.get_by_label(label, exact=True))
    click(page.get_by_role("option", name=option, exact=True))


def open_folder(page: Any, folder: str, inside_label: str) -> None:
    """Unfold the panel's ``folder`` (folded at first) unless ``inside_label`` shows already;
    return once ``inside_label`` stands still (the folder's animation ended)."""
    title = page.get_by_text(folder, exact=True).first
    title.wait_for(state="visible", timeout=TIMEOUT_MS)  # the panel is built
    target = page.get_by_text(inside_label, exact=True).first
    if not target.is_visible():
        click(title)
    still(target)
