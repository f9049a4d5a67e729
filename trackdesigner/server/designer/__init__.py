"""The 3D track designer: a viser scene, the planner thread, the live flight, a render thread.

Usage (alone, or next to the REST API in the same process)::

    designer = Designer(default_track(), host="127.0.0.1", port=8080)
    port = designer.start()        # viser may move to the next free port: this is the real one
    ...                            # e.g. uvicorn.run(create_app(settings), port=8000)
    designer.stop()

Threads (all joined by :meth:`Designer.stop`): viser's (server, callback pool), the planner
(``trackdesigner-designer-planner``), the live flight (``trackdesigner-live``, a
:class:`~.editor.DesignerFlight`) and the render thread (``trackdesigner-designer-render``).
The render thread reads the latest flight snapshot at ``render_hz`` (>= 30 Hz; between the
controller's steps, 20 Hz for the MPC, the pose is extrapolated with the snapshot's velocity)
and the MPC horizons at ``horizon_hz``. Every browser sees the same scene (viser's scene API
is shared; a reconnecting browser receives the whole scene).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from ...builtin import default_track
from ...core.track import Track
from ..jobs import FlightSpec
from .editor import DesignerFlight, DesignSnapshot, Editor
from .scene import DesignerScene, gizmo_name

__all__ = ["DesignSnapshot", "Designer", "DesignerFlight", "Editor", "gizmo_name"]

log = logging.getLogger(__name__)

RENDER_THREAD = "trackdesigner-designer-render"
DESIGNER_THREADS = ("trackdesigner-designer-planner", RENDER_THREAD, "trackdesigner-live")

FlightFactory = Callable[[Track, FlightSpec], DesignerFlight]


def default_flight(track: Track, spec: FlightSpec) -> DesignerFlight:
    """The live flight in real time (restarting 1 s after the end)."""
    return DesignerFlight(track, spec, run=True)


class Designer:
    """The designer of ``track`` on a viser server at ``host``:``port`` (0: any free port).

    ``live_session_factory(track, spec)`` builds the flight (default: a real-time
    :class:`DesignerFlight`); ``fly=False`` draws no flight at all (the scene and planner only).
    """

    def __init__(self, track: Track | None = None, *, host: str = "127.0.0.1",
                 port: int = 8080, spec: FlightSpec | None = None, fly: bool = True,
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
        self.flight: DesignerFlight | None = None
        self.errors: list[str] = []  # failed re-plans, newest last (also notified)
        self._stop = threading.Event()
        self._render: threading.Thread | None = None
        self._status: Any = None
        self.frames = 0  # drone poses sent
        self.horizon_frames = 0

    @property
    def port(self) -> int:
        """The port really bound (after :meth:`start`)."""
        if self.server is None:
            raise RuntimeError("the designer is not started")
        return self.server.get_port()

    def start(self) -> int:
        """Plan the track, open the viser server, start the threads; the bound port."""
        if self.server is not None:
            return self.port
        self._stop.clear()
        self.editor = Editor(self.track, self.spec, on_plan=self._on_plan,
                             on_error=self._on_error)
        self.server = viser.ViserServer(host=self.host, port=self.requested_port, verbose=False)
        self.server.scene.set_up_direction("+z")
        self._frame_camera()
        self.scene = DesignerScene(self.server, self.track, self.editor.post_move)
        snap = self.editor.latest()
        self.scene.set_spline(snap.plan.trajectory, snap.feasibility)
        self._status = self.server.gui.add_markdown(self._status_text(snap))
        self.editor.start()
        if self.fly:
            self.flight = self.factory(self.track, self.spec)
            self.flight.on_switch = self._switch_track
            self.flight.retarget(snap.plan)
            self.flight.start()
            self._render = threading.Thread(target=self._render_loop, name=RENDER_THREAD,
                                            daemon=True)
            self._render.start()
        return self.port

    def _switch_track(self, track: Track, spec: FlightSpec) -> None:
        """``PUT /live``: design ``track`` from now on (the planner's error propagates and
        nothing changes); redraw the gates and the spline for every browser."""
        assert self.editor is not None and self.scene is not None
        snap = self.editor.reset(track, spec)
        self.track, self.spec = track, spec
        self.scene.set_track(track)
        self.scene.set_spline(snap.plan.trajectory, snap.feasibility)
        if self._status is not None:
            self._status.content = self._status_text(snap)

    def _frame_camera(self) -> None:
        """Start browsers looking at the whole track from above one corner."""
        assert self.server is not None
        lo, hi = self.track.bounds(0.0)
        centre = (lo + hi) / 2.0
        size = float(max(hi[0] - lo[0], hi[1] - lo[1], 10.0))
        cam = self.server.initial_camera
        cam.look_at = tuple(centre)
        cam.position = (centre[0] - 0.55 * size, centre[1] - 0.75 * size, centre[2] + 0.6 * size)
        cam.up = (0.0, 0.0, 1.0)

    def stop(self) -> None:
        """Stop every designer thread and the viser server (idempotent)."""
        self._stop.set()
        if self._render is not None:
            self._render.join(5.0)
            self._render = None
        if self.editor is not None:
            self.editor.stop()
        if self.flight is not None:
            self.flight.stop()
        if self.server is not None:
            self.server.stop()
        self.server = None

    # -- planner callbacks (the planner thread) --

    def _status_text(self, snap: DesignSnapshot) -> str:
        traj = snap.plan.trajectory
        feas = snap.feasibility
        ok = "feasible" if feas is None or feas.feasible else \
            f"{len(feas.violations)} limit violation(s) (red)"
        text = (f"**{snap.track.name}**: {len(snap.track.gates)} gates, "
                f"{traj.duration_s:.2f} s, {ok}; solve {snap.solve_ms:.1f} ms")
        if snap.error is not None:
            text += f"\n\n**Re-plan failed** (keeping the last good spline): {snap.error}"
        return text

    def _on_plan(self, snap: DesignSnapshot) -> None:
        assert self.scene is not None
        self.scene.set_spline(snap.plan.trajectory, snap.feasibility)
        if self._status is not None:
            self._status.content = self._status_text(snap)
        if self.flight is not None:
            self.flight.retarget(snap.plan)

    def _on_error(self, snap: DesignSnapshot) -> None:
        msg = snap.error or "unknown error"
        self.errors.append(msg)
        if self._status is not None:
            self._status.content = self._status_text(snap)
        server = self.server
        if server is None:
            return
        for client in server.get_clients().values():
            try:
                client.add_notification("Re-plan failed", msg, auto_close_seconds=6.0,
                                        color="red")
            except Exception:  # a client that just left
                log.debug("notification to client %s failed", client.client_id, exc_info=True)

    # -- the render thread --

    def _render_loop(self) -> None:
        assert self.scene is not None and self.flight is not None
        period = 1.0 / self.render_hz
        horizon_every = 1.0 / self.horizon_hz
        last_horizon, last_flight, last_seq = 0.0, None, -1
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
                try:
                    self._draw(data, min(t0 - received, 0.1), t0 - last_horizon >= horizon_every)
                except Exception:  # a client's socket closing: keep drawing for the others
                    log.debug("render failed", exc_info=True)
                if t0 - last_horizon >= horizon_every:
                    last_horizon = t0
            self._stop.wait(max(0.0, period - (time.monotonic() - t0)))

    def _draw(self, data: Any, age_s: float, horizons: bool) -> None:
        assert self.scene is not None
        pos = np.array(data["position"], dtype=float)
        if pos.shape != (3,):
            return
        if not data["done"]:
            pos = pos + np.array(data["velocity"], dtype=float) * age_s
        self.scene.set_drone(pos, np.array(data["attitude_wxyz"], dtype=float))
        self.frames += 1
        if horizons and data["predicted"]:
            self.scene.set_horizons(np.array(data["predicted"], dtype=float),
                                    np.array(data["reference_horizon"], dtype=float))
            self.horizon_frames += 1
