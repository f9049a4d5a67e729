"""The designer used in a real browser for a while (headless Chromium, see test_browser.py):
the live figures stay true through quick edits, a timing change and a controller switch; two
browsers keep their own selection, camera and folded sections; a small indoor track fills the
view over an opaque ground; the view exports as a PNG; a tab reconnects after a restart.

Skipped without playwright and Chromium, unless ``TRACKDESIGNER_REQUIRE_BROWSER`` is set (CI)."""

from __future__ import annotations

import io
import itertools
import re
import threading
import time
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

from .browser_support import (
    TIMEOUT_MS,
    TIMEOUT_S,
    click,
    connect,
    open_folder,
    panel_left,
    pick,
    still,
    wait_for,
)
from .test_browser import CameraLog, project

TRACKS = Path(__file__).resolve().parents[2] / "trackdesigner" / "data" / "tracks"


def sync_browser(client: Any, log: CameraLog) -> None:
    """A round trip to the browser of ``client``: the server moves its camera by 1 mm and
    waits for the browser to report it; the browser handles messages in order, so it has
    every scene update sent before (a 1 mm step moves no pixel at these distances)."""
    target = np.array(client.camera.position) + np.array([0.0, 0.0, 1e-3])
    client.camera.position = tuple(target)
    wait_for(lambda: log.latest() is not None
             and np.allclose(log.latest()["position"], target, atol=2e-4),
             "the browser to report the camera the server moved")


def vector_input(page: Any, label: str, index: int) -> Any:
    """The ``index``-th number field of the panel's vector control ``label``."""
    first = page.get_by_label(label, exact=True)
    return first.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]"
                         "//input").nth(index)


def type_into(field: Any, text: str) -> None:
    click(field)
    field.fill(text)
    field.press("Enter")


def total_time_s(page: Any) -> float | None:
    """The flight time the Live status shows ("total 12.34 s")."""
    m = re.search(r"total ([0-9.]+) s", page.inner_text("body"))
    return float(m.group(1)) if m else None


class FlightClock:
    """Flight time flown since it was made (s, simulated: a busy machine slows the wall
    clock's share of it, not its meaning), across a flight's restart."""

    def __init__(self, d: Designer) -> None:
        assert d.flight is not None
        self.flight = d.flight
        self.last = self.now()
        self.flown_s = 0.0

    def now(self) -> tuple[int, float]:
        data = self.flight.latest().data
        return int(data["flight"]), float(data["t"] or 0.0)

    def advanced(self) -> float:
        """Update from the latest snapshot; the flight time flown so far."""
        n, t = self.now()
        self.flown_s += t - self.last[1] if n == self.last[0] else t
        self.last = (n, t)
        return self.flown_s


def test_live_figures_stay_true_through_edits_a_timing_change_and_a_controller_switch(
        chromium: str, live_designer: Designer, page: Any) -> None:
    d = live_designer
    assert d.flight is not None and d.panel is not None and d.scene is not None
    connect(page, d)
    wait_for(lambda: (d.flight.latest() is not None
                      and (d.flight.latest().data["t"] or 0.0) > 7.0), "7 s of flight")

    # 1. five quick numeric edits of the selected gate's z: the error stays the real one
    z = vector_input(page, "Position (m)", 2)
    for value in ("4.3", "4.6", "4.9", "5.2", "5.5"):
        type_into(z, value)
    wait_for(lambda: d.editor.latest().track.gates[0].position[2] == 5.5, "the last edit")
    assert d.editor.wait_idle(TIMEOUT_S)
    wait_for(lambda: d.flight.current().plan.trajectory is d.editor.latest().plan.trajectory,
             "the flight to fly the last edit's plan")
    # the error over 3 s of flight after 1 s of it (the blend into the new plan), counted in
    # flight time: a busy machine stretches the wall time, not the flight's
    clock = FlightClock(d)
    edit_flight, edit_t = clock.last
    wait_for(lambda: clock.advanced() >= 1.0, "1 s of flight after the last edit")
    errors = []

    def sampled_errors() -> bool:
        data = d.flight.latest().data
        if not data["done"]:
            errors.append(data["position_error_m"])
        return clock.advanced() >= 4.0

    wait_for(sampled_errors, "3 s of flight sampled after the blend")
    assert errors and max(errors) < 0.05, max(errors)  # the bug showed 0.3-0.5 m, for good
    # what the plot shows, from the last edit on (the edits' blend incl.), once the panel (its
    # render thread) caught up with the flight
    last_flight, last_t = clock.last
    wait_for(lambda: d.panel._plot_flight != last_flight
             or (d.panel._plot and d.panel._plot[-1][0] >= last_t), "the plot to catch up")
    plotted = [e for t, e, _, _ in list(d.panel._plot)
               if d.panel._plot_flight != edit_flight or t >= edit_t]
    assert plotted and max(plotted) < 0.15, plotted

    # 2. constant speed 8 -> 11 m/s: flight time and the shown total only move forward, and
    # the speed change flies on (the same flight)
    open_folder(page, "Timing & planner", "Degree")
    pick(page, "Timing", "Constant speed")
    wait_for(lambda: d.editor.spec.timing_mode == "speed", "constant-speed timing")
    wait_for(lambda: not d.flight.latest().data["done"], "a flight under way")
    # (was racy: the flight ending by itself in the 2 s window failed "not started over", and
    # on a busy machine a page read takes seconds, so 20 of them outlast a flight; now a
    # thread records the server's flight every 10 ms, a new flight is allowed only after the
    # one before ended by itself, and the page is read until a second of flight has passed)
    records: list[tuple[int, float, bool]] = []  # (flight, t, done), from the server
    shown: list[tuple[int, float]] = []  # (records so far, total shown in the page)
    recording = threading.Event()

    def record() -> None:
        while not recording.is_set():
            data = d.flight.latest().data
            records.append((int(data["flight"]), float(data["t"] or 0.0), bool(data["done"])))
            recording.wait(0.01)

    def read_page() -> None:
        s = total_time_s(page)
        if s is not None:
            shown.append((len(records), s))

    recorder = threading.Thread(target=record, daemon=True, name="test-flight-recorder")
    recorder.start()
    try:
        wait_for(lambda: records, "the first flight record")
        read_page()
        type_into(page.get_by_label("Speed (m/s)", exact=True), "11")
        wait_for(lambda: d.editor.spec.speed_mps == 11.0, "11 m/s")
        clock = FlightClock(d)
        clock.last, clock.flown_s = records[0][:2], 0.0  # flight time since the first record

        def sampled() -> bool:  # the page read till a second of flight after the first record
            read_page()
            time.sleep(0.1)
            return clock.advanced() > 1.0 and len(shown) >= 3

        wait_for(sampled, "a second of flight at 11 m/s", detail=lambda: records[-3:])
    finally:
        recording.set()
        recorder.join(TIMEOUT_S)
    ended = len(records)  # the first record of a flight that began by itself (or the end)
    for k, ((n0, t0, done0), (n1, t1, _)) in enumerate(itertools.pairwise(records)):
        if n1 != n0:  # not started over: only after the flight before ended by itself
            assert done0, records[max(0, k - 3):k + 3]
            ended = min(ended, k + 1)
        else:
            assert t1 >= t0, records[max(0, k - 3):k + 3]  # flight time only moves forward
    totals = [v for at, v in shown if at < ended]
    assert all(b >= a - 0.11 for a, b in itertools.pairwise(totals)), shown
    assert clock.flown_s > 1.0
    # the plots go on with the flight (once the panel's render thread caught up with it)
    last_flight, last_t = clock.last
    wait_for(lambda: d.panel._plot_flight != last_flight
             or (d.panel._plot and d.panel._plot[-1][0] >= last_t),
             "the plots to go on with the flight")

    # 3. the LQR has no horizon: the MPC's drawing goes, and comes back with the MPC
    open_folder(page, "Flight", "Reset flight")
    wait_for(lambda: d.scene.predicted.visible, "the MPC's horizon")
    pick(page, "Controller", "LQR")
    wait_for(lambda: not d.scene.predicted.visible and not d.scene.reference.visible,
             "the horizon hidden with the LQR")
    pick(page, "Controller", "MPC")
    wait_for(lambda: d.scene.predicted.visible, "the horizon back with the MPC")


def test_two_browsers_keep_their_own_selection_camera_and_folders(
        live_designer: Designer, pages: tuple[Any, Any]) -> None:
    d = live_designer
    a, b = pages
    ca, cb = connect(a, d), connect(b, d)
    log_a = CameraLog(ca)
    assert d.scene is not None
    options = d.view(ca.client_id).gate.options

    pick(a, "Gate", options[5])
    wait_for(lambda: d.scene.selected(ca.client_id) == 5, "A's selection")
    assert d.scene.selected(cb.client_id) == 0
    assert b.get_by_label("Gate", exact=True).input_value() == options[0]
    assert vector_input(b, "Position (m)", 0).input_value() == f"{d.track.gates[0].position[0]:g}"

    # B's camera settles on the first view (its first report may come before the server's
    # initial camera reached it); from then on it stays still
    first_view = np.array(d.server.initial_camera.position)
    wait_for(lambda: np.allclose(cb.camera.position, first_view, atol=0.02)
             and np.allclose(ca.camera.position, first_view, atol=0.02),
             "both browsers to report the first view")
    log_b = CameraLog(cb)
    b_before, a_before = np.array(cb.camera.position), np.array(ca.camera.position)
    follow = a.get_by_label("Follow the drone", exact=True)
    click(follow)
    wait_for(lambda: d.view(ca.client_id).follow.value, "A's chase camera on")
    chase_m = 4 * 4.0 * d.scene.scale.gate_m

    def chasing() -> bool:
        # A chases the drone (4 openings behind it, smoothed; the first view was > 80 m away)
        drone = np.array(d.scene.drone.position)
        near = np.linalg.norm(np.array(ca.camera.position) - drone) < chase_m
        latest = log_a.latest()  # and A's browser went along
        return near and latest is not None and np.linalg.norm(
            latest["position"] - a_before) > 1.0

    wait_for(chasing, "A's camera to chase the drone, in the server and in A's browser",
             detail=lambda: (np.array(ca.camera.position).round(1),
                             np.array(d.scene.drone.position).round(1), log_a.latest()))
    np.testing.assert_allclose(cb.camera.position, b_before, atol=1e-6)  # B's: where it was
    assert all(np.allclose(st["position"], b_before, atol=1e-6) for st in log_b.states)
    click(follow)

    # A folds the Live section; B still sees its plots
    click(a.get_by_text("Live", exact=True).first)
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
        log = CameraLog(client)
        box = still(page.locator("canvas").first)
        wait_for(lambda: abs(client.camera.aspect - box["width"] / box["height"]) < 0.02,
                 "the browser's camera")
        cam = {"position": np.array(client.camera.position),
               "wxyz": np.array(client.camera.wxyz), "fov": float(client.camera.fov)}
        uv, depth = project(cam, box, track_points(track))
        left = panel_left(page)
        free_px = left - box["x"]
        assert np.all(depth > 0.1) and uv[:, 0].max() < left, uv
        spread = uv.max(axis=0) - uv.min(axis=0)
        assert spread[0] > 0.6 * free_px or spread[1] > 0.6 * box["height"], spread
        for gate in track.gates:
            corners = np.array(gate.position) + np.array([[0, -0.2, -0.2], [0, 0.2, 0.2]])
            size = np.ptp(project(cam, box, corners)[0], axis=0)
            assert np.linalg.norm(size) > 40.0, (gate.name, size)
        scale = d.scene.scale
        assert scale.arrow_m == pytest.approx(0.4) and scale.start_axes_m < 0.2

        # the ground: an opaque surface under the course (ground colour where nothing else
        # is), once the browser drew it (the server's scene has it from the start)
        assert d.scene.ground is not None
        lo, hi = track.bounds(0.0)
        ground = np.array([lo[0] - 0.4 * scale.margin_m, (lo[1] + hi[1]) / 2, 0.0])
        (px,), _ = project(cam, box, ground[None])
        assert box["x"] < px[0] < left and box["y"] < px[1] < box["height"], px
        seen: list[np.ndarray] = []

        def ground_rgb() -> np.ndarray:
            png = page.screenshot(clip={"x": float(px[0]) - 4, "y": float(px[1]) - 4,
                                        "width": 9, "height": 9})
            seen.append(np.median(np.asarray(Image.open(io.BytesIO(png)).convert("RGB"),
                                             dtype=float).reshape(-1, 3), axis=0))
            return seen[-1]

        def green(rgb: np.ndarray) -> bool:
            return bool(rgb[1] > rgb[0] and rgb[1] > rgb[2]
                        and np.abs(rgb - np.array(GROUND_COLOUR)).max() < 90)

        wait_for(lambda: green(ground_rgb()), f"the ground drawn at pixel {px.round()}",
                 detail=lambda: seen[-1])
        rgb = seen[-1]
        assert rgb[1] > rgb[0] and rgb[1] > rgb[2], rgb  # green, as GROUND_COLOUR
        assert np.abs(rgb - np.array(GROUND_COLOUR)).max() < 90, rgb

        # the flown path, coloured by its error (dark purple on the reference): drawn in
        # its colours, not the grey viser's client gives a line whose colours change in place
        # (racy as it was: after a fixed sleep the browser may not yet have the redrawn
        # line, or may still show the first one, coloured even with the bug; now: the server
        # re-created the line twice, a camera round trip proves the browser has those
        # messages, then its pixels are waited for)
        d.panel.show_flown.value = True
        wait_for(lambda: len(d._path) > 10 and d.scene.flown_shown, "the flown path")
        names = {d.scene.flown.name}  # /flown/lineN, a new N each time it is re-created

        def redrawn_twice() -> bool:
            names.add(d.scene.flown.name)
            return len(names) >= 3

        wait_for(redrawn_twice, "the flown path redrawn twice", detail=lambda: names)
        sync_browser(client, log)
        purple: list[int] = []

        def purple_px() -> int:
            shot = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"),
                              dtype=int)
            r, g, bl = shot[..., 0], shot[..., 1], shot[..., 2]
            # plasma's low end (13, 8, 135); not the drone's blue axis (0, 0, 255)
            purple.append(np.count_nonzero((r < 90) & (g < 60) & (bl > 100) & (bl < 200)))
            return purple[-1]

        wait_for(lambda: purple_px() > 30, "the flown path drawn in plasma's colours",
                 detail=lambda: f"{purple[-1]} dark purple pixels")

        # Save view as PNG: the browser downloads this view, full HD
        button = page.get_by_role("button", name="Save view as PNG")
        with page.expect_download(timeout=TIMEOUT_MS) as download:
            click(button)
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
    from playwright.sync_api import expect

    d = Designer(default_track(), port=0, fly=False)
    d.start()
    port = d.port
    try:
        connect(page, d)
        page.get_by_text("Connected", exact=True).first.wait_for(timeout=TIMEOUT_MS)
    finally:
        d.stop()
    # the page saw the server go (its title bar no longer says Connected)
    page.get_by_text("Connected", exact=True).first.wait_for(state="detached",
                                                             timeout=TIMEOUT_MS)
    again = Designer(default_track(), port=port, fly=False)
    again.start()
    try:
        assert again.port == port
        page.bring_to_front()
        # (no bound on how long it took: that is the machine's load; it reconnects by itself)
        wait_for(lambda: again.views, "the tab to reconnect")
        page.get_by_text("Connected", exact=True).first.wait_for(timeout=TIMEOUT_MS)
        expect(page.get_by_label("Gate", exact=True)).to_have_value(
            next(iter(again.views.values())).gate.options[0], timeout=TIMEOUT_MS)
    finally:
        again.stop()
