"""The 3D designer in a real browser: headless Chromium (Debian's, driven by Playwright) opens
the viser page; the first view shows every gate left of the panel; the test picks a gate in the
panel's dropdown, drags that gate's transform gizmo WITH THE MOUSE at that first view (the
selected gate's handles keep a constant size on screen), and the server sees the gate move,
re-plans, and redraws the spline; a click on another gate's opening selects it.

Locating the gizmo on screen: viser reports every browser's camera to the server
(``client.camera``); its pose ``wxyz``/``position`` is T_world_camera in the OpenCV convention
(+z forward, +y down, +x right), ``fov`` is the vertical field of view in radians. A world point
``p`` is at ``p_c = R.T @ (p - position)`` in the camera frame and at the canvas pixel
``(W/2 + f x_c/z_c, H/2 + f y_c/z_c)`` with ``f = (H/2) / tan(fov/2)``. The whole track is ~110 m
across; the selected gate's handles are ``GIZMO_PX`` pixels long at any distance, so the test
presses on its local-z translate arrow part-way along its shaft at the first view and drags it
upwards on screen.

Needs ``playwright`` (Python) and a Chromium at /usr/bin/chromium (``apt-get install
chromium``); ``playwright install`` is not used. Without them the test is skipped, unless
``TRACKDESIGNER_REQUIRE_BROWSER`` is set (CI sets it): then it fails.
"""

from __future__ import annotations

import io
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import viser
import viser.transforms as tf

from trackdesigner.server.designer import Designer
from trackdesigner.server.designer.app import track_points
from trackdesigner.server.designer.scene import GIZMO_PX

from .browser_support import (
    TIMEOUT_MS,
    TIMEOUT_S,
    click,
    connect,
    next_frames,
    open_folder,
    panel_left,
    pick,
    still,
    wait_for,
)

GATE = 7  # G8: mid-track, its neighbours far away
CAMERA_OFFSET = np.array([-3.0, -3.5, 1.5])  # camera position in the gate's frame, m (~4.8 m)
GRAB_FRACTIONS = (0.45, 0.35, 0.55)  # along the z arrow's shaft (one per attempt; the
# rotation arcs meet the axes near 0.65, the cone starts at 0.8)
DRAG_PX = 30.0  # at the first view a pixel is ~0.2 m
DRAG_STEPS = 5


class CameraLog:
    """The camera states a browser reports (viser's ``camera.on_update``: only messages from
    the browser, never the server's own assignments), starting with the last one before the
    log was made (viser lists a client once its first camera came; make the log before the
    server assigns that browser's camera)."""

    def __init__(self, client: viser.ClientHandle) -> None:
        self._lock = threading.Lock()
        self.states: list[dict[str, Any]] = []
        self._record(client.camera)
        client.camera.on_update(self._record)

    def _record(self, cam: viser.CameraHandle) -> None:
        state = {"position": np.array(cam.position, dtype=float),
                 "wxyz": np.array(cam.wxyz, dtype=float), "fov": float(cam.fov),
                 "aspect": float(cam.aspect), "look_at": np.array(cam.look_at, dtype=float)}
        with self._lock:
            self.states.append(state)

    def latest(self) -> dict[str, Any] | None:
        with self._lock:
            return self.states[-1] if self.states else None


def project(cam: dict[str, Any], box: dict[str, float], points: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """Page pixels (N, 2) of world points (N, 3) and their depths (N,) in front of ``cam``
    (viser's OpenCV-style camera: +z forward, +y down, +x right) on the canvas ``box``."""
    r_world_cam = tf.SO3(cam["wxyz"]).as_matrix()
    pc = (np.atleast_2d(points) - cam["position"]) @ r_world_cam  # rows: R.T @ (p - t)
    f = (box["height"] / 2.0) / np.tan(cam["fov"] / 2.0)
    uv = np.stack([box["x"] + box["width"] / 2.0 + f * pc[:, 0] / pc[:, 2],
                   box["y"] + box["height"] / 2.0 + f * pc[:, 1] / pc[:, 2]], axis=1)
    return uv, pc[:, 2]


def inside(uv: np.ndarray, box: dict[str, float], margin: float = 0.0) -> bool:
    return bool(np.all((uv[:, 0] >= box["x"] + margin)
                       & (uv[:, 0] <= box["x"] + box["width"] - margin)
                       & (uv[:, 1] >= box["y"] + margin)
                       & (uv[:, 1] <= box["y"] + box["height"] - margin)))


def blue_at(page: Any, uv: np.ndarray, radius: float = 6.0) -> bool:
    """Whether a blue-dominant pixel (the gizmo's z axis is drei's #2080ff) is near ``uv``."""
    from PIL import Image

    png = page.screenshot(clip={"x": float(uv[0]) - radius, "y": float(uv[1]) - radius,
                                "width": 2 * radius + 1, "height": 2 * radius + 1})
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return bool(np.any((b - r > 100) & (b - g > 40)))


def point_camera_at_gate(client: viser.ClientHandle, log: CameraLog, gate_pos: np.ndarray,
                         cam_pos: np.ndarray, page: Any) -> dict[str, Any]:
    """Move the browser's camera (server side) and return the pose the browser then reports."""
    client.camera.position = cam_pos
    client.camera.look_at = gate_pos

    def echoed() -> dict[str, Any] | None:
        s = log.latest()
        if s is not None and np.allclose(s["position"], cam_pos, atol=0.02) \
                and np.allclose(s["look_at"], gate_pos, atol=0.02):
            return s
        return None

    wait_for(echoed, "the browser to report the camera pointed at the gate")
    next_frames(page)
    return wait_for(echoed, "the camera to stay on the gate")


def test_dragging_a_gizmo_with_the_mouse_moves_the_gate_and_replans(
        chromium: str, live_designer: Designer, page: Any, tmp_path: Path) -> None:
    # (fixture order: skip before starting anything; the browser closes before the designer)
    from playwright.sync_api import expect

    designer = live_designer
    assert designer.server is not None and designer.scene is not None
    assert designer.editor is not None
    server, scene, editor = designer.server, designer.scene, designer.editor

    # -- the scene: the browser connects (the server has its client and its own view) and
    # draws the canvas --
    client = connect(page, designer)
    assert len(server.get_clients()) == 1
    log = CameraLog(client)
    box = still(page.locator("canvas").first)
    assert box is not None and box["width"] > 600 and box["height"] > 400, box
    next_frames(page, 2)

    # the projection convention, on the initial view (the whole track framed from a corner):
    # every gate's frame is in front of the camera, inside the canvas and left of the panel,
    # and the track fills the free part of the window
    # (nothing was assigned to this client's camera yet: this is what the browser reported)
    wait_for(lambda: abs(client.camera.aspect - box["width"] / box["height"]) < 0.02,
             "the browser to report its camera for the whole canvas")
    cam0 = {"position": np.array(client.camera.position), "wxyz": np.array(client.camera.wxyz),
            "fov": float(client.camera.fov)}
    uv0, depth0 = project(cam0, box, track_points(designer.track))
    assert np.all(depth0 > 1.0), depth0
    assert inside(uv0, box, margin=10.0), uv0
    left = panel_left(page)
    free_px = left - box["x"]
    assert uv0[:, 0].max() < left - 10.0, (uv0[:, 0].max(), left)
    spread = uv0.max(axis=0) - uv0.min(axis=0)
    assert spread[0] > 0.6 * free_px or spread[1] > 0.6 * box["height"], spread

    # -- pick gate GATE in the dropdown: this browser's handles move to it --
    view = designer.view(client.client_id)
    assert view is not None and scene.selected(client.client_id) == 0
    label = view.gate.options[GATE]
    pick(page, "Gate", label)
    wait_for(lambda: scene.selected(client.client_id) == GATE, "the dropdown to select the gate")
    gizmo = scene._selected[client.client_id].gizmo  # this browser's variant, with handles

    # -- drag gate GATE's local z arrow upwards on screen, at the first view --
    gate = designer.track.gates[GATE]
    before_pos = np.array(gizmo.position, dtype=float)
    before_spline = np.array(scene.spline.points, dtype=float)
    before_solves = editor.solves
    np.testing.assert_allclose(before_pos, gate.position, atol=1e-6)

    phases: list[str] = []  # the gizmo's drag events from the browser, in order

    @gizmo.on_update
    async def record(event: viser.TransformControlsEvent) -> None:  # on viser's event loop
        phases.append(event.phase)

    def drag_done(cam: dict[str, Any]) -> Callable[[], bool]:
        """The browser told the server how the drag went: the gizmo's "end" (a drag), or
        a camera that moved away from ``cam`` without a gizmo "start" (a missed arrow orbits
        the view; a pressed handle keeps the camera still). Both come in order over the
        one websocket, so no fixed wait decides."""
        def done() -> bool:
            if "end" in phases:
                return True
            s = log.latest()
            return "start" not in phases and s is not None and not np.allclose(
                s["position"], cam["position"], atol=0.02)
        return done

    attempts: list[str] = []
    moved, e_z = None, np.zeros(3)
    f_px = (box["height"] / 2.0) / np.tan(cam0["fov"] / 2.0)
    for frac in GRAB_FRACTIONS:
        # (re)set the first view: a drag that missed the arrow would have orbited it
        gate_pos = np.array(gizmo.position, dtype=float)
        r_gate = tf.SO3(np.array(gizmo.wxyz, dtype=float)).as_matrix()
        e_z = r_gate[:, 2]
        cam_pos = cam0["position"]
        cam = point_camera_at_gate(client, log, np.array(server.initial_camera.look_at),
                                   cam_pos, page)
        depth_m = project(cam, box, gate_pos[None])[1][0]
        arrow_m = GIZMO_PX * depth_m / f_px  # the handles' length at the gate's depth
        uv, depth = project(cam, box, np.array([gate_pos, gate_pos + e_z * frac * arrow_m,
                                                gate_pos + e_z * arrow_m]))
        assert np.all(depth > 1.0) and inside(uv, box, margin=40.0), (uv, depth)
        centre, grab, tip = uv
        # the arrow must point up on screen (so the drag below pulls along it), grabbable
        assert tip[1] < centre[1] - 0.5 * GIZMO_PX, (centre, tip)
        hit = page.evaluate("([x, y]) => document.elementFromPoint(x, y)?.tagName ?? null",
                            [float(grab[0]), float(grab[1])])
        assert hit == "CANVAS", f"something covers the gizmo at {grab}: {hit}"
        direction = (tip - centre) / np.linalg.norm(tip - centre)

        # hover (r3f raycasts on pointer moves), press, pull along the arrow, release
        page.mouse.move(float(grab[0]) - 10.0, float(grab[1]) + 5.0)
        page.mouse.move(float(grab[0]), float(grab[1]))
        next_frames(page, 1)
        page.mouse.down()
        for k in range(1, DRAG_STEPS + 1):
            target = grab + direction * DRAG_PX * k / DRAG_STEPS
            page.mouse.move(float(target[0]), float(target[1]))
        next_frames(page, 1)
        page.mouse.up()

        wait_for(drag_done(cam), "the browser to report the drag (gizmo end, or an orbit)")
        ended = "end" in phases
        shift = np.array(gizmo.position, dtype=float) - gate_pos
        if ended and np.linalg.norm(shift) > 0.05:
            moved = np.array(gizmo.position, dtype=float) - before_pos
            break
        # diagnose: is the (blue) z arrow drawn where the projection put it?
        point_camera_at_gate(client, log, np.array(server.initial_camera.look_at), cam_pos,
                             page)
        attempts.append(f"grab at {frac:.2f} of the shaft, pixel {grab.round(1)}: drag events "
                        f"{phases}, shift {shift.round(3)}, wxyz {np.round(gizmo.wxyz, 3)}, "
                        f"z arrow drawn there: {blue_at(page, grab)}")
        phases.clear()
    assert moved is not None, "the mouse drag never moved the gizmo: " + "; ".join(attempts)

    assert phases[0] == "start" and "update" in phases, phases
    # the gate moved along its local z (up), by a metre or more (a pixel is ~0.2 m here)
    along = float(moved @ e_z)
    assert along > 0.5, moved
    assert abs(along) > 0.8 * np.linalg.norm(moved), moved

    # the planner re-solved on the final pose and the spline changed
    final = np.array(gizmo.position, dtype=float)
    wait_for(lambda: np.allclose(editor.latest().track.gates[GATE].position, final, atol=1e-6),
             "the planner to solve on the dragged pose")
    assert editor.wait_idle(TIMEOUT_S)
    assert editor.solves > before_solves
    snap = editor.latest()
    assert snap.error is None, snap.error
    np.testing.assert_allclose(snap.track.gates[GATE].position, gizmo.position, atol=1e-6)
    after_spline = np.array(scene.spline.points, dtype=float)
    assert after_spline.shape == before_spline.shape
    assert np.abs(after_spline - before_spline).max() > 0.05

    # the drone flew meanwhile (the render thread streamed its pose)
    assert designer.flight is not None and designer.frames > 0

    # the status panel (lenient: another panel may surround it)
    name = designer.track.name
    wait_for(lambda: name in page.inner_text("body"), f"the status text naming {name!r}")

    # a click on another gate's opening (from close by) selects that gate in this browser
    other = designer.track.gates[3]
    r_other = tf.SO3(np.array(other.quaternion_wxyz)).as_matrix()
    cam = point_camera_at_gate(client, log, np.array(other.position),
                               np.array(other.position) + r_other @ CAMERA_OFFSET, page)
    (centre_px,), _ = project(cam, box, np.array(other.position)[None])
    page.mouse.click(float(centre_px[0]), float(centre_px[1]))
    wait_for(lambda: scene.selected(client.client_id) == 3, "a click on G4's opening")
    # (what the browser shows once the server's new value arrived)
    expect(page.get_by_label("Gate", exact=True)).to_have_value(view.gate.options[3],
                                                                 timeout=TIMEOUT_MS)

    # the panel, clicked in the browser: pause and play the flight, add a gate after the
    # selected one; the scene gets its gizmo, named by its place
    flight = designer.flight
    open_folder(page, "Flight", "Reset flight")
    click(page.get_by_role("button", name="Pause"))
    wait_for(lambda: flight.paused, "the Pause button to pause the flight")
    click(page.get_by_role("button", name="Play"))
    wait_for(lambda: not flight.paused, "the Play button to resume the flight")
    n_gates = len(editor.latest().track.gates)
    click(page.get_by_role("button", name="Add after"))
    wait_for(lambda: len(scene.gizmos) == n_gates + 1, "Add after to add a gate and its gizmo")
    assert editor.wait_idle(TIMEOUT_S) and editor.latest().error is None
    gates = editor.latest().track.gates
    assert len(gates) == n_gates + 1
    assert scene.selected(client.client_id) == 4  # the new gate, after G4

    shot = tmp_path / "designer.png"
    next_frames(page, 1)
    page.screenshot(path=str(shot))
    assert shot.is_file() and shot.stat().st_size > 10_000, shot


def test_the_race_line_button_plans_in_the_background_and_the_flight_switches(
        page: Any) -> None:
    """In a real browser: "Plan race line" shows its progress while the drone keeps flying,
    then the race line becomes the design's plan (faster than the within-limits one) and the
    flight's, and the panel says so; Cancel is enabled only while it runs."""
    from dataclasses import replace

    from playwright.sync_api import expect

    from trackdesigner.app.flight import FlightSpec
    from trackdesigner.io.files import load_track

    tracks = Path(__file__).resolve().parents[2] / "trackdesigner" / "data" / "tracks"
    track = replace(load_track(tracks / "uzh_split_s_togt_gates.json"), laps=1)
    d = Designer(track, port=0, spec=FlightSpec(vehicle="cpc"))
    d.start()
    try:
        assert d.editor is not None and d.panel is not None and d.flight is not None
        before = d.editor.latest().plan.trajectory
        connect(page, d)
        open_folder(page, "Race line", "Plan race line")
        click(page.get_by_role("button", name="Plan race line"))
        wait_for(lambda: d.editor.racing or d.editor.latest().plan.race is not None,
                 "the race line to start")
        snap = wait_for(lambda: d.editor.latest() if d.editor.latest().plan.race is not None
                        else None, "the race line to be published")
        assert snap.plan.trajectory.gate_times_s[-1] < before.gate_times_s[-1]
        assert snap.plan.feasibility is not None and snap.plan.feasibility.feasible
        wait_for(lambda: "race line: lap" in d.panel.race_status.content, "the panel's status")
        page.get_by_text("race line: lap").wait_for(timeout=TIMEOUT_MS)  # what it shows
        expect(page.get_by_role("button", name="Cancel")).to_be_disabled(timeout=TIMEOUT_MS)
        wait_for(lambda: d.flight.current().plan.trajectory is snap.plan.trajectory,
                 "the flight to switch to the race line")
    finally:
        d.stop()
