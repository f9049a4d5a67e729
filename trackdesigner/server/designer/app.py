"""The 3D track designer: a viser scene, the planner thread, the live flight, a render thread.

Usage (alone, or next to the REST API in the same process)::

    designer = Designer(default_track(), host="127.0.0.1", port=8080)
    port = designer.start()        # viser may move to the next free port: this is the real one
    ...                            # e.g. uvicorn.run(create_app(settings), port=8000)
    designer.stop()

Threads (all joined by :meth:`Designer.stop`): viser's (server, callback pool), the planner
(``trackdesigner-designer-planner``), the live flight (``trackdesigner-live``, a
:class:`~trackdesigner.server.api.live.LiveSession` of the designed track) and the render
thread (``trackdesigner-designer-render``).
The render thread reads the latest flight snapshot at ``render_hz`` (>= 30 Hz; between the
controller's steps, 20 Hz for the MPC, the pose is extrapolated with the snapshot's velocity)
and the MPC horizons at ``horizon_hz``. Every browser sees the same track and flight (viser's
shared scene and panel; a reconnecting browser receives the whole scene); each browser has its
own selected gate, gizmo handles, chase camera and panel folding (:mod:`.browser`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from trackdesigner.app.flight import FlightSpec
from trackdesigner.app.summary import contact_advice, track_warnings
from trackdesigner.core.geometry.frames import rotmat_from_quat
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.planning.feasibility import Violation
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.track.model import Pole, Track
from trackdesigner.io.builtin import default_track
from trackdesigner.server.api.live import LiveSession
from trackdesigner.server.api.store import Store
from trackdesigner.server.designer.browser import BrowserView
from trackdesigner.server.designer.editor import DesignSnapshot, Editor
from trackdesigner.server.designer.files import FilesPanel
from trackdesigner.server.designer.panel import Panel
from trackdesigner.server.designer.scene import DesignerScene, frame_view, gate_outline

log = logging.getLogger(__name__)

RENDER_THREAD = "trackdesigner-designer-render"
PANEL_HZ = 10.0  # status and plots
FLOWN_EVERY_S = 0.5  # the flown path's redraw (a whole new line each time)
FOLLOW_BEHIND, FOLLOW_ABOVE, FOLLOW_AHEAD_S = 4.0, 1.7, 0.4  # the chase camera: openings
# behind and above the drone, looking this far ahead
FOLLOW_SMOOTHING = 0.25  # of the way to the new camera pose per rendered frame
DESIGNER_THREADS = ("trackdesigner-designer-planner", RENDER_THREAD, "trackdesigner-live")

FlightFactory = Callable[[Track, FlightSpec, "Store | None"], LiveSession]


def default_flight(track: Track, spec: FlightSpec, store: Store | None) -> LiveSession:
    """The live flight of ``track`` in real time (restarting 1 s after the end); ``PUT /live``
    finds track ids in ``store``."""
    return LiveSession(store, track=track, spec=spec, run=True)


def what_to_try(first: Violation, track: Track, traj: Trajectory) -> str:
    """A suggestion for the first broken rule of a plan of ``track`` (for the ground and the
    arena in the right direction, naming the gates there: :func:`contact_advice`)."""
    kind = first.kind.value
    if kind in ("gate_frame", "obstacle"):
        return ("Try moving the gates apart or turning the one before it, or Within opening "
                "(Timing & planner).")
    if kind in ("ground", "arena"):
        advice = contact_advice(first, track, traj)
        return f"Try to {advice}."
    return "Try the Within limits timing or a lower speed (Timing & planner)."


class Designer:
    """The designer of ``track`` on a viser server at ``host``:``port`` (0: any free port).

    ``store``: the track store of the Files panel and of ``PUT /live`` (the REST API's, handed
    to both; None: no store). ``live_session_factory(track, spec, store)`` builds the flight
    (default: a real-time :class:`LiveSession`); ``fly=False`` draws no flight at all (the
    scene and planner only).
    """

    def __init__(self, track: Track | None = None, *, host: str = "127.0.0.1",
                 port: int = 8080, spec: FlightSpec | None = None, fly: bool = True,
                 store: Store | None = None,
                 live_session_factory: FlightFactory | None = None,
                 render_hz: float = 40.0, horizon_hz: float = 20.0) -> None:
        self.track = track or default_track()
        self.host, self.requested_port = host, port
        self.spec = spec or FlightSpec()
        self.fly = fly
        self.factory = live_session_factory or default_flight
        self.render_hz, self.horizon_hz = render_hz, horizon_hz
        self.server: viser.ViserServer | None = None
        self.scene: DesignerScene | None = None
        self.editor: Editor | None = None
        self.flight: LiveSession | None = None
        self.errors: deque[str] = deque(maxlen=100)  # failed re-plans, newest last
        self._notices: dict[tuple[int, str], Any] = {}  # (client, title) -> shown notification
        self._stop = threading.Event()
        self._render: threading.Thread | None = None
        self._status: Any = None
        self.panel: Panel | None = None
        self.files: FilesPanel | None = None
        self.store = store
        self._layout = 0
        self._flown: Trajectory | None = None
        self.views: dict[int, BrowserView] = {}  # client id -> that browser's own controls
        self._views_lock = threading.Lock()
        self._path: list[tuple[int, FloatArray, float]] = []  # (lap, position, error) flown
        self._last_lap: tuple[FloatArray, FloatArray] | None = None  # its points, errors
        self._flown_drawn = 0.0  # when the flown path was last sent (monotonic s)
        self._draw_lock = threading.Lock()
        self.frames = 0  # drone poses sent
        self.horizon_frames = 0

    @property
    def port(self) -> int:
        """The port really bound (after :meth:`start`)."""
        if self.server is None:
            raise RuntimeError("the designer is not started")
        return self.server.get_port()

    def start(self) -> int:
        """Plan the track, open the viser server, build the scene and the panel, start the
        threads; the bound port."""
        if self.server is not None:
            return self.port
        self._stop.clear()
        self.editor = Editor(self.track, self.spec, on_plan=self._on_plan,
                             on_error=self._on_error)
        self.server = viser.ViserServer(host=self.host, port=self.requested_port, verbose=False)
        self.server.gui.configure_theme(control_width="large")
        self.server.scene.set_up_direction("+z")
        self._frame_camera()
        editor = self.editor
        self.scene = DesignerScene(self.server, self.track, self._gate_moved,
                                   on_drag_start=lambda i: editor.mark_undo_point(),
                                   on_gate_clicked=self._gate_clicked)
        snap = self.editor.latest()
        self._layout = snap.layout
        self.scene.set_spline(snap.plan.trajectory, snap.feasibility)
        self._status = self.server.gui.add_markdown(self._status_text(snap), order=-1)
        if self.fly:
            self.flight = self.factory(self.track, self.spec, self.store)
            self.flight.before_switch = self._switch_track
        self.panel = Panel(self.server, self.editor, flight=self.flight, notify=self.notify,
                           on_colour_by_speed=self._colour_by_speed,
                           on_show_flown=self._show_flown)
        self.files = FilesPanel(self.server.gui, current=self._current,
                                open_track=self.open_track, store=self._store,
                                notify=self.notify, order=4)
        self.server.on_client_connect(self._client_connected)
        self.server.on_client_disconnect(self._client_left)
        for client in self.server.get_clients().values():
            self._client_connected(client)
        self.editor.start()
        if self.flight is not None:
            self.flight.retarget(snap.plan)
            self.flight.start()
            self._render = threading.Thread(target=self._render_loop, name=RENDER_THREAD,
                                            daemon=True)
            self._render.start()
        return self.port

    # -- what the panel and the files call --

    def notify(self, client: viser.ClientHandle | None, title: str, message: str,
               error: bool) -> None:
        """A notification to ``client`` (None: every browser). A new one replaces the same
        browser's shown notification of the same title (repeated crashes do not pile up)."""
        server = self.server
        if server is None:
            return
        clients = [client] if client is not None else list(server.get_clients().values())
        for c in clients:
            key = (c.client_id, title)
            try:
                old = self._notices.pop(key, None)
                if old is not None:
                    old.remove()
                self._notices[key] = c.add_notification(
                    title, message, auto_close_seconds=8.0 if error else 4.0,
                    color="red" if error else "green")
            except Exception:  # a client that just left
                log.debug("notification to a client failed", exc_info=True)

    def _current(self) -> tuple[Track, Trajectory]:
        assert self.editor is not None
        snap = self.editor.latest()
        return snap.track, snap.plan.trajectory

    def _store(self) -> Store | None:
        return self.store

    def _colour_by_speed(self, on: bool) -> None:
        assert self.scene is not None and self.editor is not None
        with self._draw_lock:
            self.scene.colour_by_speed = on
            snap = self.editor.latest()
            self.scene.set_spline(snap.plan.trajectory, snap.feasibility)

    def open_track(self, track: Track, store_id: str | None = None) -> None:
        """Design ``track`` from now on (the current spec); the flight starts over on it.
        Raises the planner's TrackDesignerError, everything staying as it was."""
        assert self.editor is not None
        snap = self._redesign(track, self.editor.spec)
        if self.flight is not None:
            self.flight.retarget(snap.plan, restart=True)

    def _gate_moved(self, i: int, position: FloatArray, wxyz: FloatArray) -> None:
        assert self.editor is not None
        self.editor.post_move(i, position, wxyz)

    # -- each browser's own view (viser's thread pool) --

    def _client_connected(self, client: viser.ClientHandle) -> None:
        """A browser arrived (or reloaded): its own View and Selected gate controls."""
        if self.editor is None or self.scene is None or self._stop.is_set():
            return
        with self._views_lock:
            if client.client_id in self.views:
                return
            self.views[client.client_id] = BrowserView(client, self.editor, self.scene,
                                                       self.notify)

    def _client_left(self, client: viser.ClientHandle) -> None:
        with self._views_lock:
            self.views.pop(client.client_id, None)
        if self.scene is not None:
            self.scene.forget(client.client_id)
        for key in [k for k in self._notices if k[0] == client.client_id]:
            self._notices.pop(key, None)

    def view(self, client_id: int) -> BrowserView | None:
        """The browser ``client_id``'s own controls (None: not connected)."""
        with self._views_lock:
            return self.views.get(client_id)

    def _gate_clicked(self, client_id: int, i: int) -> None:
        view = self.view(client_id)
        if view is not None:
            view.select(i)

    def _show_flown(self, on: bool) -> None:
        assert self.scene is not None
        with self._draw_lock:
            if on and self._last_lap is not None:
                self.scene.set_flown(*self._last_lap)
            self.scene.show_flown(on)

    def _switch_track(self, track: Track, spec: FlightSpec) -> None:
        """``PUT /live``: design ``track`` from now on (the planner's error propagates and
        nothing changes); redraw the gates and the spline for every browser."""
        self._redesign(track, spec)  # the flight restarts on it in LiveSession.switch
        if self.files is not None:
            self.files.set_store_id(None)

    def _redesign(self, track: Track, spec: FlightSpec) -> DesignSnapshot:
        """Design ``track`` with ``spec`` from now on and draw it (the flight is the caller's
        to restart); the planner's error propagates, nothing changing."""
        assert self.editor is not None
        snap = self.editor.reset(track, spec)
        self.track, self.spec = track, spec
        self._flown = snap.plan.trajectory
        self._show(snap)
        return snap

    def _show(self, snap: DesignSnapshot) -> None:
        """Draw ``snap``: the gates (if their layout changed), the spline, status, panel."""
        assert self.scene is not None
        with self._draw_lock:
            if snap.layout != self._layout:
                self._layout = snap.layout
                self.scene.set_track(snap.track)
            self.scene.set_spline(snap.plan.trajectory, snap.feasibility)
            if self._status is not None:
                self._status.content = self._status_text(snap)
            if self.panel is not None:
                self.panel.sync(snap)
            with self._views_lock:
                views = list(self.views.values())
            for view in views:
                try:
                    view.sync(snap)
                except Exception:  # a browser that just left
                    log.debug("view sync failed", exc_info=True)

    def _frame_camera(self) -> None:
        """Start browsers looking at the whole track from above one corner, as close as
        keeps every gate's frame (and the start) in the part of the window the panel leaves
        free."""
        assert self.server is not None
        cam = self.server.initial_camera
        position, look_at = frame_view(track_points(self.track), float(cam.fov))
        cam.look_at = tuple(look_at)
        cam.position = tuple(position)
        cam.up = (0.0, 0.0, 1.0)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop every designer thread and the viser server (idempotent), waiting for each
        thread at most ``timeout_s`` (the process's shutdown passes a short one: the live
        flight may be compiling the simulator, which nothing interrupts)."""
        self._stop.set()
        with self._views_lock:
            self.views.clear()
        if self._render is not None:
            self._render.join(timeout_s)
            self._render = None
        if self.editor is not None:
            self.editor.stop(timeout_s)
        if self.flight is not None:
            self.flight.stop(timeout_s)
        if self.server is not None:
            self.server.stop()
        self.server = None

    # -- planner callbacks (the planner thread) --

    def _status_text(self, snap: DesignSnapshot) -> str:
        traj = snap.plan.trajectory
        feas = snap.feasibility
        ok = ("checking the limits" if feas is None else "flyable, within the limits"
              if feas.feasible else f"{len(feas.violations)} problem(s) (red)")
        what = " (race line)" if snap.plan.race is not None else ""
        solve = (f"{snap.solve_ms / 1e3:.1f} s" if snap.solve_ms >= 1e3
                 else f"{snap.solve_ms:.1f} ms")
        text = (f"**{snap.track.name}**: {len(snap.track.gates)} gates, "
                f"{traj.duration_s:.2f} s{what}, {ok}; solve {solve}")
        if feas is not None and feas.violations:
            first = feas.violations[0]
            text += f"\n\nFirst: {first.describe()}. {what_to_try(first, snap.track, traj)}"
        for warning in track_warnings(snap.track):
            text += f"\n\nWarning: {warning}."
        if snap.error is not None:
            text += f"\n\n**Re-plan failed** (keeping the last good spline): {snap.error}"
        return text

    def _on_plan(self, snap: DesignSnapshot) -> None:
        self._show(snap)
        if self.flight is not None and snap.plan.trajectory is not self._flown:
            self._flown = snap.plan.trajectory  # not again for its limits check
            self.flight.retarget(snap.plan)

    def _on_error(self, snap: DesignSnapshot) -> None:
        msg = snap.error or "unknown error"
        self.errors.append(msg)
        self._show(snap)
        self.notify(None, "Change refused" if snap.layout == self._layout else
                    "Re-plan failed", f"{msg} (keeping the last good spline)", True)

    # -- the render thread --

    def _render_loop(self) -> None:
        assert self.scene is not None and self.flight is not None
        period = 1.0 / self.render_hz
        horizon_every = 1.0 / self.horizon_hz
        last_horizon, last_flight, last_seq, last_panel = 0.0, None, -1, 0.0
        received = time.monotonic()
        while not self._stop.is_set():
            t0 = time.monotonic()
            snap = self.flight.latest()
            if snap is not None:
                data = snap.data
                if snap.seq != last_seq:
                    last_seq, received = snap.seq, t0
                if data["flight"] != last_flight:
                    last_flight = data["flight"]
                    self.scene.reset_trail()
                    self._path.clear()
                    self._last_lap = None
                try:
                    self._draw(data, min(t0 - received, 0.1), t0 - last_horizon >= horizon_every)
                except Exception:  # a client's socket closing: keep drawing for the others
                    log.debug("render failed", exc_info=True)
                if t0 - last_horizon >= horizon_every:
                    last_horizon = t0
                if self.panel is not None and t0 - last_panel >= 1.0 / PANEL_HZ:
                    last_panel = t0
                    self._record_path(data)
                    try:
                        self.panel.update_live(data)
                    except Exception:
                        log.debug("panel update failed", exc_info=True)
            self._stop.wait(max(0.0, period - (time.monotonic() - t0)))

    def _record_path(self, data: Any) -> None:
        """Keep the flown positions and errors of this lap; at a lap's end it becomes the
        last lap the ground-truth overlay draws (the lap so far until one is complete)."""
        assert self.scene is not None and self.panel is not None
        err, lap = data.get("position_error_m"), int(data.get("lap") or 0)
        pos = np.array(data["position"], dtype=float)
        if err is None or pos.shape != (3,) or not np.isfinite(pos).all() \
                or data.get("paused"):
            return
        if self._path and self._path[-1][0] != lap:  # a lap ended: it is the last lap now
            self._last_lap = (np.array([p for _, p, _ in self._path]),
                              np.array([e for _, _, e in self._path]))
            self._path.clear()
        if not data["done"]:
            self._path.append((lap, pos, float(err)))
        now = time.monotonic()
        if self.panel.show_flown.value and now - self._flown_drawn >= FLOWN_EVERY_S:
            self._flown_drawn = now
            pts = self._last_lap
            if pts is None and len(self._path) >= 2:
                pts = (np.array([p for _, p, _ in self._path]),
                       np.array([e for _, _, e in self._path]))
            if pts is not None:
                with self._draw_lock:
                    self.scene.set_flown(*pts)

    def _follow(self, view: BrowserView, pos: FloatArray, vel: FloatArray) -> None:
        """Chase camera for one browser: behind the drone along its horizontal velocity,
        above it, looking a little ahead; smoothed so the view does not shake. Distances are
        in gate openings (a 1.5 m gate: 6 m behind, 2.5 m above)."""
        assert self.scene is not None
        gate_m = self.scene.scale.gate_m
        v_h = np.array([vel[0], vel[1], 0.0])
        speed = float(np.linalg.norm(v_h))
        heading = v_h / speed if speed > 0.5 * gate_m else view.chase_heading
        view.chase_heading = heading
        eye = pos - FOLLOW_BEHIND * gate_m * heading + np.array([0.0, 0.0, FOLLOW_ABOVE * gate_m])
        target = pos + FOLLOW_AHEAD_S * vel
        if view.chase is not None:
            eye = view.chase[0] + FOLLOW_SMOOTHING * (eye - view.chase[0])
            target = view.chase[1] + FOLLOW_SMOOTHING * (target - view.chase[1])
        view.chase = (eye, target)
        client = view.client
        with client.atomic():
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.position = tuple(eye)
            client.camera.look_at = tuple(target)

    def _draw(self, data: Any, age_s: float, horizons: bool) -> None:
        assert self.scene is not None
        pos = np.array(data["position"], dtype=float)
        if pos.shape != (3,):
            return
        if not data["done"] and not data.get("paused", False):
            scale = float(data.get("time_scale", 1.0) or 1.0)
            pos = pos + np.array(data["velocity"], dtype=float) * age_s * scale
        self.scene.set_drone(pos, np.array(data["attitude_wxyz"], dtype=float))
        self.frames += 1
        with self._views_lock:
            views = list(self.views.values())
        vel = np.array(data["velocity"], dtype=float)
        for view in views:
            if view.follow.value:
                try:
                    self._follow(view, pos, vel)
                except Exception:  # a browser that just left
                    log.debug("chase camera failed", exc_info=True)
            else:
                view.chase = None  # start afresh next time
        if horizons:
            predicted = np.array(data["predicted"] or np.zeros((0, 3)), dtype=float)
            reference = np.array(data["reference_horizon"] or np.zeros((0, 3)), dtype=float)
            self.scene.set_horizons(predicted, reference)
            if predicted.size:
                self.horizon_frames += 1


def track_points(track: Track) -> FloatArray:
    """What the first view must show: every gate's outer frame corners, the start and the
    obstacles' centres, world m, shape (N, 3)."""
    pts: list[FloatArray] = []
    for gate in track.gates:
        R = rotmat_from_quat(gate.quaternion_wxyz)
        corners = gate_outline(gate, gate.border_m)[:, 0, :]
        pts.extend(np.array(gate.position) + corners @ R.T)
    if track.start is not None:
        pts.append(np.array(track.start.position))
    for obstacle in track.obstacles:
        pts.append(np.array(obstacle.position if isinstance(obstacle, Pole) else obstacle.center))
    return np.array(pts, dtype=float)
