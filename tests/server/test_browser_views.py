"""The designer used in a real browser for a while (headless Chromium, see test_browser.py):
the live figures stay true through quick edits, a timing change and a controller switch; two
browsers keep their own selection, camera and folded sections; a small indoor track fills the
view over an opaque ground; the view exports as a PNG; a tab reconnects after a restart.

Skipped without playwright and Chromium, unless ``TRACKDESIGNER_REQUIRE_BROWSER`` is set (CI)."""

from __future__ import annotations

import io
import itertools
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from trackdesigner.app.flight import FlightSpec
from trackdesigner.io.builtin import default_track
from trackdesigner.io.files import load_track
from trackdesigner.server.designer import Designer
from trackdesigner.server.designer.app import track_points
from trackdesigner.server.designer.scene import GROUND_COLOUR

from .browser_support import CHROMIUM_ARGS, TIMEOUT_S, VIEWPORT
from .test_browser import (
    CameraLog,
    next_frames,
    open_folder,
    panel_left,
    pick,
    project,
    wait_for,
)

TRACKS = Path(__file__).resolve().parents[2] / "trackdesigner" / "data" / "tracks"


def connect(page: Any, d: Designer) -> Any:
    """Open the designer in ``page``; the page's viser client."""
    assert d.server is not None
    before = set(d.server.get_clients())
    page.goto(f"http://127.0.0.1:{d.port}/")
    page.wait_for_selector("canvas", state="visible")
    new = wait_for(lambda: set(d.server.get_clients()) - before, "the page to connect")
    client = d.server.get_clients()[min(new)]
    wait_for(lambda: d.view(client.client_id), "the browser's own view")
    return client


def vector_input(page: Any, label: str, index: int) -> Any:
    """The ``index``-th number field of the panel's vector control ``label``."""
    first = page.get_by_label(label, exact=True)
    return first.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]"
                         "//input").nth(index)


def type_into(field: Any, text: str) -> None:
    field.scroll_into_view_if_needed()
    field.click()
    field.fill(text)
    field.press("Enter")


def total_time_s(page: Any) -> float | None:
    """The flight time the Live status shows ("total 12.34 s")."""
    m = re.search(r"total ([0-9.]+) s", page.inner_text("body"))
    return float(m.group(1)) if m else None


def test_live_figures_stay_true_through_edits_a_timing_change_and_a_controller_switch(
        chromium: str, live_designer: Designer, page: Any) -> None:
    d = live_designer
    assert d.flight is not None and d.panel is not None and d.scene is not None
    connect(page, d)
    wait_for(lambda: (d.flight.latest() is not None
                      and (d.flight.latest().data["t"] or 0.0) > 7.0), "7 s of flight",
             timeout_s=60.0)

    # 1. five quick numeric edits of the selected gate's z: the error stays the real one
    z = vector_input(page, "Position (m)", 2)
    for value in ("4.3", "4.6", "4.9", "5.2", "5.5"):
        type_into(z, value)
    wait_for(lambda: d.editor.latest().track.gates[0].position[2] == 5.5, "the last edit")
    time.sleep(1.0)
    errors = []
    t_end = time.monotonic() + 3.0
    while time.monotonic() < t_end:
        data = d.flight.latest().data
        if not data["done"]:
            errors.append(data["position_error_m"])
        time.sleep(0.05)
    assert errors and max(errors) < 0.05, max(errors)  # the bug showed 0.3-0.5 m, for good
    plotted = [e for _, e, _, _ in list(d.panel._plot)[-40:]]
    assert max(plotted) < 0.15, max(plotted)  # what the plot shows (the edits' blend incl.)

    # 2. constant speed 8 -> 11 m/s: flight time and the shown total only move forward, and
    # the speed change flies on (the same flight)
    open_folder(page, "Timing & planner", "Degree")
    pick(page, "Timing", "Constant speed")
    wait_for(lambda: d.editor.spec.timing_mode == "speed", "constant-speed timing")
    wait_for(lambda: not d.flight.latest().data["done"], "a flight under way")
    seen: list[tuple[int, float]] = []
    shown: list[float] = []

    def sample() -> None:
        data = d.flight.latest().data
        seen.append((int(data["flight"]), float(data["t"] or 0.0)))
        s = total_time_s(page)
        if s is not None:
            shown.append(s)

    sample()
    type_into(page.get_by_label("Speed (m/s)", exact=True), "11")
    wait_for(lambda: d.editor.spec.speed_mps == 11.0, "11 m/s")
    for _ in range(20):
        sample()
        time.sleep(0.1)
    assert len({n for n, _ in seen}) == 1, seen  # not started over
    times = [t for _, t in seen]
    assert all(b >= a for a, b in itertools.pairwise(times)), times
    assert all(b >= a - 0.11 for a, b in itertools.pairwise(shown)), shown
    assert times[-1] > times[0] + 1.0
    plot_t = [t for t, _, _, _ in d.panel._plot]
    assert plot_t[-1] >= times[-1] - 0.5  # the plots go on with the flight

    # 3. the LQR has no horizon: the MPC's drawing goes, and comes back with the MPC
    open_folder(page, "Flight", "Reset flight")
    wait_for(lambda: d.scene.predicted.visible, "the MPC's horizon")
    pick(page, "Controller", "LQR")
    wait_for(lambda: not d.scene.predicted.visible and not d.scene.reference.visible,
             "the horizon hidden with the LQR")
    pick(page, "Controller", "MPC")
    wait_for(lambda: d.scene.predicted.visible, "the horizon back with the MPC")


@pytest.fixture
def pages(chromium: str) -> Iterator[tuple[Any, Any]]:
    """Two headless Chromiums, a page each: two browsers of the designer (each its own
    window with focus, as two users' are)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browsers = [pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS,
                                       headless=True, timeout=60_000) for _ in range(2)]
        try:
            a, b = (br.new_page(viewport=VIEWPORT) for br in browsers)
            for pg in (a, b):
                pg.set_default_timeout(TIMEOUT_S * 1000)
            yield a, b
        finally:
            for br in browsers:
                br.close()


def test_two_browsers_keep_their_own_selection_camera_and_folders(
        live_designer: Designer, pages: tuple[Any, Any]) -> None:
    d = live_designer
    a, b = pages
    ca, cb = connect(a, d), connect(b, d)
    log_a, log_b = CameraLog(ca), CameraLog(cb)
    assert d.scene is not None
    options = d.view(ca.client_id).gate.options

    pick(a, "Gate", options[5])
    wait_for(lambda: d.scene.selected(ca.client_id) == 5, "A's selection")
    assert d.scene.selected(cb.client_id) == 0
    assert b.get_by_label("Gate", exact=True).input_value() == options[0]
    assert vector_input(b, "Position (m)", 0).input_value() == f"{d.track.gates[0].position[0]:g}"

    b.mouse.move(300, 400)  # B reports its camera once more, then stays still
    next_frames(b, 3)
    time.sleep(0.5)
    b_before, a_before = np.array(cb.camera.position), np.array(ca.camera.position)
    follow = a.get_by_label("Follow the drone", exact=True)
    follow.scroll_into_view_if_needed()
    follow.click()
    wait_for(lambda: d.view(ca.client_id).follow.value, "A's chase camera on")
    time.sleep(2.0)
    drone = np.array(d.scene.drone.position)
    # A chases the drone (4 openings behind it, smoothed; the first view was > 80 m away)
    assert np.linalg.norm(np.array(ca.camera.position) - drone) < 4 * 4.0 * d.scene.scale.gate_m
    assert log_a.latest() is not None and np.linalg.norm(
        log_a.latest()["position"] - a_before) > 1.0  # and A's browser went along
    np.testing.assert_allclose(cb.camera.position, b_before, atol=1e-6)  # B's: where it was
    assert all(np.allclose(st["position"], b_before, atol=1e-6) for st in log_b.states)
    follow.click()

    # A folds the Live section; B still sees its plots
    a.get_by_text("Live", exact=True).first.click()
    wait_for(lambda: not a.get_by_text("Position error (m)").first.is_visible(), "A's fold")
    assert b.get_by_text("Position error (m)").first.is_visible()


def test_a_small_indoor_track_fills_the_view_over_the_ground(chromium: str, page: Any,
                                                             tmp_path: Path) -> None:
    """The 2.5 m lsy course (0.4 m gates): framed to fill the free part of the window, every
    opening tens of pixels wide, markers sized from the gates, an opaque ground under it; the
    view saved as a PNG."""
    from PIL import Image

    track = load_track(TRACKS / "lsy_drone_racing_2025_26.json")
    d = Designer(track, port=0, spec=FlightSpec(vehicle="crazyflie"))
    d.start()
    try:
        assert d.scene is not None
        client = connect(page, d)
        box = page.locator("canvas").first.bounding_box()
        wait_for(lambda: abs(client.camera.aspect - box["width"] / box["height"]) < 0.02,
                 "the browser's camera")
        cam = {"position": np.array(client.camera.position),
               "wxyz": np.array(client.camera.wxyz), "fov": float(client.camera.fov)}
        uv, depth = project(cam, box, track_points(track))
        free_px = panel_left(page) - box["x"]
        assert np.all(depth > 0.1) and uv[:, 0].max() < panel_left(page), uv
        spread = uv.max(axis=0) - uv.min(axis=0)
        assert spread[0] > 0.6 * free_px or spread[1] > 0.6 * box["height"], spread
        for gate in track.gates:
            corners = np.array(gate.position) + np.array([[0, -0.2, -0.2], [0, 0.2, 0.2]])
            size = np.ptp(project(cam, box, corners)[0], axis=0)
            assert np.linalg.norm(size) > 40.0, (gate.name, size)
        scale = d.scene.scale
        assert scale.arrow_m == pytest.approx(0.4) and scale.start_axes_m < 0.2

        # the ground: an opaque surface under the course (ground colour where nothing else is)
        next_frames(page, 3)
        lo, hi = track.bounds(0.0)
        ground = np.array([lo[0] - 0.4 * scale.margin_m, (lo[1] + hi[1]) / 2, 0.0])
        (px,), _ = project(cam, box, ground[None])
        assert box["x"] < px[0] < panel_left(page) and box["y"] < px[1] < box["height"], px
        png = page.screenshot(clip={"x": float(px[0]) - 4, "y": float(px[1]) - 4,
                                    "width": 9, "height": 9})
        rgb = np.median(np.asarray(Image.open(io.BytesIO(png)).convert("RGB"),
                                   dtype=float).reshape(-1, 3), axis=0)
        assert rgb[1] > rgb[0] and rgb[1] > rgb[2], rgb  # green, as GROUND_COLOUR
        assert np.abs(rgb - np.array(GROUND_COLOUR)).max() < 90, rgb

        # the flown path, coloured by its error (dark purple on the reference): drawn in
        # its colours, not the grey viser's client gives a line whose colours change in place
        d.panel.show_flown.value = True
        wait_for(lambda: len(d._path) > 10 and d.scene.flown_shown, "the flown path")
        time.sleep(1.0)
        next_frames(page, 3)
        shot = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"), dtype=int)
        r, g, bl = shot[..., 0], shot[..., 1], shot[..., 2]
        # plasma's low end (13, 8, 135); not the drone's blue axis (0, 0, 255)
        assert np.count_nonzero((r < 90) & (g < 60) & (bl > 100) & (bl < 200)) > 30


        # Save view as PNG: the browser downloads this view, full HD
        button = page.get_by_role("button", name="Save view as PNG")
        button.scroll_into_view_if_needed()
        with page.expect_download(timeout=TIMEOUT_S * 1000) as download:
            button.click()
        path = tmp_path / download.value.suggested_filename
        download.value.save_as(path)
        assert path.suffix == ".png"
        with Image.open(path) as img:
            assert img.size == (1920, 1080)
    finally:
        d.stop()


def test_a_tab_reconnects_after_the_server_restarts(chromium: str, page: Any) -> None:
    """viser's page retries every second while it has focus: after a restart on the same
    port it is connected again, with the whole scene and its own controls."""
    d = Designer(default_track(), port=0, fly=False)
    d.start()
    port = d.port
    try:
        connect(page, d)
        page.get_by_text("Connected").first.wait_for()
    finally:
        d.stop()
    page.get_by_text("Connected").first.wait_for(state="detached", timeout=TIMEOUT_S * 1000)
    again = Designer(default_track(), port=port, fly=False)
    again.start()
    try:
        assert again.port == port
        page.bring_to_front()
        t0 = time.monotonic()
        wait_for(lambda: again.views, "the tab to reconnect")
        page.get_by_text("Connected").first.wait_for()
        assert time.monotonic() - t0 < 10.0
        assert page.get_by_label("Gate", exact=True).input_value() == \
            next(iter(again.views.values())).gate.options[0]
    finally:
        again.stop()
