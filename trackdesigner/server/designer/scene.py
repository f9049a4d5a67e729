"""The designer's 3D scene on a ``viser.ViserServer`` (shared by every connected browser).

Frames: the viser world is the track's world frame (z-up, metres); poses are wxyz quaternions
(the track's and viser's order). Scene node names (findable with ``server.scene``):

* ``/ground`` the ground grid and ``/ground/plane`` the ground as a surface (a path below it
  is hidden, as underground); ``/start`` the start pose (a frame); ``/arena`` the flight volume
  (a wireframe box, if the track has one); ``/obstacles/{i}`` the track's poles and boxes;
* ``/gates/G{i}/gizmo`` gate ``i``'s transform gizmo (its pose IS the gate's pose); its
  children ``frame`` (the opening, line segments in the gate's y-z plane, and the outer edge of
  the frame ``border``; a sphere waypoint is a translucent ``sphere``), ``pane`` (an almost
  clear surface in the opening: click it to select the gate), ``arrow`` (direction of flight,
  local +x) and ``label`` (the gate's name) move with it in the browser without a round trip.
  The shared (broadcast) gizmos show no handles; each browser's selected gate gets that
  browser's own variant of the same node with translate and rotate handles of a constant size
  on screen (viser draws a client's variant instead of the shared one, for that client only),
  so stacked gates never show overlapping handles and one browser's selection is its own;
* ``/spline`` the planned trajectory (its line a numbered child), green (or coloured by
  speed), red where it breaks
  the vehicle's limits;
* ``/drone`` the quadrotor (children ``body``, ``arms``, ``label``), ``/trail`` its recent
  path;
* ``/mpc/predicted`` (blue arrows) and ``/mpc/reference`` (red): the MPC's horizons (hidden
  while the controller has none, e.g. the LQR);
* ``/flown`` the flown path of the last lap, coloured by the position error (the ground-truth
  overlay, hidden unless switched on).

Sizes follow the track (:class:`SceneScale`): arrows, the start axes, labels, the drone and the
grid are sized from the gates' openings and the track's extent, so a 2.5 m indoor course and a
110 m outdoor one both read well.

Every method only assigns to handles; they are called from the designer's threads.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from trackdesigner.core.geometry.frames import quat_from_euler_zyx
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.planning.feasibility import FeasibilityReport
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.track.model import Gate, Pole, Track

SPLINE_SAMPLES = 600  # polyline points of the spline (constant: handles keep their shape)
TRAIL_POINTS = 90  # 3 s at 30 Hz
HORIZON_MAX = 200
GREEN, RED, BLUE = (40, 200, 70), (230, 40, 40), (40, 90, 240)
GATE_COLOUR, ARROW_COLOUR, TRAIL_COLOUR = (255, 140, 0), (255, 200, 0), (120, 120, 120)
GROUND_COLOUR, OBSTACLE_COLOUR, ARENA_COLOUR = (110, 140, 110), (150, 60, 160), (90, 90, 200)
FLOWN_COLOURMAP = "plasma"  # the flown path's error colours (0 to FLOWN_ERROR_TOP_M and up)
FLOWN_POINTS = 800  # polyline points of the flown path (its lap resampled to these)
FLOWN_PX = 4.0  # its width on screen
FLOWN_ERROR_TOP_M = 0.25  # at least this error is the colour map's top
SPLINE_PX, GATE_PX = 3.0, 3.0  # line widths in screen pixels: visible from across the track
GIZMO_PX = 110.0  # the selected gate's handles, in screen pixels at any distance
PANE_OPACITY = 0.06  # the clickable surface in a gate's opening
POLE_UP = (1.0, 0.0, 0.0, 0.0)  # viser's cylinder axis is its local z (checked in the browser)

GateMoved = Callable[[int, FloatArray, FloatArray], None]
GateClicked = Callable[[int, int], None]  # (client id, gate index)
ARM_M = 0.15  # the drawn drone's arm at SceneScale.drone 1

log = logging.getLogger(__name__)


def gizmo_name(i: int) -> str:
    """The scene name of gate ``i``'s transform gizmo (0-based index into ``track.gates``)."""
    return f"/gates/G{i}/gizmo"


def gate_outline(gate: Gate, grow_m: float = 0.0) -> FloatArray:
    """The opening's four edges in the gate frame (y width, z height), grown by ``grow_m`` on
    every side (the frame's outer edge: ``gate.border_m``), shape (4, 2, 3)."""
    hw, hh = gate.width_m / 2.0 + grow_m, gate.height_m / 2.0 + grow_m
    c = np.array([[0, -hw, -hh], [0, hw, -hh], [0, hw, hh], [0, -hw, hh]], dtype=float)
    return np.stack([c, np.roll(c, -1, axis=0)], axis=1)


def polyline_segments(points: FloatArray) -> FloatArray:
    """Consecutive points (N, 3) as N-1 segments, shape (N-1, 2, 3)."""
    p = np.asarray(points, dtype=float)
    if p.shape[0] < 2:
        p = np.vstack([p, p]) if p.shape[0] else np.zeros((2, 3))
    return np.stack([p[:-1], p[1:]], axis=1)


def speed_colours(speed_mps: FloatArray) -> FloatArray:
    """Colours (N, 3) uint8 of speeds (N,) m/s on matplotlib's viridis, 0 to the maximum."""
    import matplotlib

    top = max(float(np.max(speed_mps)), 1e-9) if speed_mps.size else 1.0
    rgba = matplotlib.colormaps["viridis"](np.clip(speed_mps / top, 0.0, 1.0))
    return (np.asarray(rgba)[:, :3] * 255.0).round().astype(np.uint8)


def spline_geometry(traj: Trajectory, report: FeasibilityReport | None,
                    n: int = SPLINE_SAMPLES, by_speed: bool = False
                    ) -> tuple[FloatArray, FloatArray]:
    """Segments (n-1, 2, 3) sampled uniformly in time and their colours (n-1, 2, 3) uint8:
    red where a segment's start time lies inside a feasibility violation, else green (or,
    ``by_speed``, the speed at the segment's start on viridis)."""
    t = np.linspace(0.0, traj.duration_s, n)
    pos, vel = traj.evaluate_up_to(t, 1)
    segs = polyline_segments(pos)
    bad = np.zeros(n - 1, dtype=bool)
    if report is not None:
        t0 = t[:-1]
        for v in report.violations:
            bad |= (t0 >= v.t_start_s - 1e-9) & (t0 <= v.t_end_s + 1e-9)
    base = (speed_colours(np.linalg.norm(vel[:-1], axis=1)) if by_speed
            else np.broadcast_to(np.array(GREEN, dtype=np.uint8), (n - 1, 3)))
    colours = np.where(bad[:, None], np.array(RED, dtype=np.uint8), base)
    colours = np.broadcast_to(colours[:, None, :], (n - 1, 2, 3)).astype(np.uint8)
    return segs, colours


@dataclass(frozen=True)
class SceneScale:
    """Marker sizes (m) for a track: ``gate_m`` the median gate opening (its larger side, or a
    sphere's diameter), ``extent_m`` the larger horizontal side of the gates' bounding box."""

    gate_m: float
    extent_m: float

    @classmethod
    def of(cls, track: Track) -> SceneScale:
        sizes = [2.0 * g.radius_m if g.is_sphere and g.radius_m else max(g.width_m, g.height_m)
                 for g in track.gates]
        lo, hi = track.bounds(0.0)
        extent = float(max(hi[0] - lo[0], hi[1] - lo[1]))
        return cls(float(np.median(sizes)), max(extent, float(np.median(sizes))))

    @property
    def arrow_m(self) -> float:
        """The direction-of-flight arrow: as long as the opening (1.5 m on a 1.5 m gate)."""
        return self.gate_m

    @property
    def start_axes_m(self) -> float:
        return 0.4 * self.gate_m

    @property
    def label_gap_m(self) -> float:
        """Between a gate's top and its label."""
        return 0.2 * self.gate_m

    @property
    def drone(self) -> float:
        """The drone's drawing scale (1: a 0.3 m racer), kept to a fraction of the opening."""
        return float(np.clip(self.gate_m / 1.5, 0.2, 1.0))

    @property
    def cell_m(self) -> float:
        """The ground grid's cell: a power of ten, 10-100 cells across the track."""
        return float(10.0 ** np.floor(np.log10(max(self.extent_m, 1e-3) / 10.0)))

    @property
    def margin_m(self) -> float:
        """Ground beyond the gates on every side."""
        return max(0.3 * self.extent_m, 2.0 * self.gate_m)


def quad_arms(arm_m: float = ARM_M) -> FloatArray:
    """Two crossed arms of ``arm_m`` from the centre in the body frame (x forward),
    shape (2, 2, 3)."""
    a = arm_m / np.sqrt(2.0)
    return np.array([[[a, a, 0], [-a, -a, 0]], [[a, -a, 0], [-a, a, 0]]], dtype=float)


def error_colours(error_m: FloatArray, top_m: float = FLOWN_ERROR_TOP_M) -> FloatArray:
    """Colours (N, 3) uint8 of position errors (N,) m on the flown path's colour map, 0 to
    ``max(top_m, largest error)``."""
    import matplotlib

    top = max(top_m, float(np.max(error_m)) if error_m.size else 0.0)
    rgba = matplotlib.colormaps[FLOWN_COLOURMAP](np.clip(error_m / top, 0.0, 1.0))
    return (np.asarray(rgba)[:, :3] * 255.0).round().astype(np.uint8)


def resample_polyline(points: FloatArray, values: FloatArray, n: int
                      ) -> tuple[FloatArray, FloatArray]:
    """``points`` (M, 3) with ``values`` (M,) at ``n`` points evenly spaced in index (M < n:
    the last point repeated), so a fixed-shape handle can draw any length."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    v = np.asarray(values, dtype=float).reshape(-1)
    if p.shape[0] == 0:
        return np.zeros((n, 3)), np.zeros(n)
    idx = np.minimum(np.round(np.linspace(0.0, p.shape[0] - 1, n)).astype(int), p.shape[0] - 1)
    return p[idx], v[idx]


@dataclass
class _Selected:
    """One browser's selected gate: the browser, the index and its own gizmo variant."""

    client: viser.ClientHandle
    index: int
    gizmo: viser.TransformControlsHandle
    dragging: bool = False


class DesignerScene:
    """The scene nodes and the methods that update them."""

    def __init__(self, server: viser.ViserServer, track: Track,
                 on_gate_moved: GateMoved,
                 on_drag_start: Callable[[int], None] | None = None,
                 on_gate_clicked: GateClicked | None = None) -> None:
        self.server = server
        self.on_gate_moved = on_gate_moved
        self.on_drag_start = on_drag_start  # a browser starts dragging gate i
        self.on_gate_clicked = on_gate_clicked  # a browser clicks gate i's opening
        self.scale = SceneScale.of(track)
        self._environment: list[Any] = []
        self.gizmos: list[viser.TransformControlsHandle] = []
        self._selected: dict[int, _Selected] = {}  # client id -> its selected gate
        self._lock = threading.RLock()  # gizmos and selections (viser's pool, our threads)
        self._drawn: Trajectory | None = None
        self.colour_by_speed = False  # the panel's choice: green, or viridis by speed
        self._start: Any = None
        self.ground: Any = None
        self._ground_plane: Any = None
        self._drone_parts: list[Any] = []
        scene = server.scene
        self.set_track(track)
        start = track.start
        # A line's colours are set by re-creating it under a new name (viser 1.1's browser
        # client draws a line whose colours changed in place, or that replaced a line of the
        # same name, in grey): /spline and /flown are frames, their lines numbered children.
        self._lines = 0
        scene.add_frame("/spline", show_axes=False)
        self.spline = self._new_line("/spline", np.zeros((SPLINE_SAMPLES - 1, 2, 3)), GREEN,
                                     SPLINE_PX)
        self._spline_colours: Any = np.asarray(self.spline.colors)  # uint8 (N, 2, 3)
        p0 = np.array(start.position) if start is not None else track.gate_centres[0]
        self.drone = scene.add_frame("/drone", show_axes=True, axes_length=0.25,
                                     axes_radius=0.012, position=p0)
        self._draw_drone()
        self._trail = np.repeat(p0[None], TRAIL_POINTS, axis=0)
        self._trail_len = 0
        self.trail = scene.add_line_segments("/trail", polyline_segments(self._trail),
                                             TRAIL_COLOUR, thickness=2.0, thickness_units="screen")
        # The prediction as arrows from each predicted point to the next (the paper's Fig. 5),
        # the reference as a line.
        self.predicted = scene.add_arrows("/mpc/predicted", np.zeros((1, 2, 3)), BLUE,
                                          shaft_radius=0.025, head_radius=0.07,
                                          head_length=0.15)
        self.reference = scene.add_line_segments("/mpc/reference", np.zeros((1, 2, 3)), RED,
                                                 thickness=3.0, thickness_units="screen")
        self._size_horizons()
        self._flown_frame = scene.add_frame("/flown", show_axes=False, visible=False)
        self.flown = self._new_line("/flown", np.zeros((1, 2, 3)), (13, 8, 135), FLOWN_PX)

    def _new_line(self, parent: str, segments: FloatArray, colours: Any, px: float,
                  old: viser.LineSegmentsHandle | None = None) -> viser.LineSegmentsHandle:
        """A line (segments (N, 2, 3), colours (N, 2, 3) uint8 or one RGB) ``px`` wide on
        screen, under ``parent`` by a name not used before; ``old`` removed."""
        if old is not None:
            old.remove()
        self._lines += 1
        return self.server.scene.add_line_segments(
            f"{parent}/line{self._lines}", segments, colours, thickness=px,
            thickness_units="screen")

    def _draw_drone(self) -> None:
        """The drone's body, arms and label, sized by :attr:`SceneScale.drone`."""
        for h in self._drone_parts:
            h.remove()
        k, scene = self.scale.drone, self.server.scene
        self.drone.axes_length, self.drone.axes_radius = 0.25 * k, 0.012 * k
        self._drone_parts = [
            scene.add_box("/drone/body", color=(30, 30, 30),
                          dimensions=(0.12 * k, 0.08 * k, 0.04 * k)),
            scene.add_line_segments("/drone/arms", quad_arms(ARM_M * k), (200, 30, 30),
                                    thickness=0.02 * k),
            # below the drone: the gates' labels are above their frames
            scene.add_label("/drone/label", "drone", position=(0.0, 0.0, -0.15 * k),
                            anchor="top-center", font_screen_scale=0.8)]
        if hasattr(self, "predicted"):
            self._size_horizons()

    def _size_horizons(self) -> None:
        """The MPC's prediction arrows at the drone's scale."""
        k = self.scale.drone
        self.predicted.shaft_radius = 0.025 * k
        self.predicted.head_radius = 0.07 * k
        self.predicted.head_length = 0.15 * k

    def _draw_ground(self, track: Track) -> None:
        """The ground under the track: a grid and an opaque surface just below it (a path
        under the ground is hidden by it, seen from above)."""
        sc = self.scale
        lo, hi = track.bounds(sc.margin_m)
        centre = (lo + hi) / 2.0
        size = float(max(hi[0] - lo[0], hi[1] - lo[1]))
        if self.ground is not None:
            self.ground.remove()  # and its child, the plane
        scene = self.server.scene
        self.ground = scene.add_grid("/ground", size, size, plane="xy", cell_size=sc.cell_m,
                                     section_size=5.0 * sc.cell_m,
                                     position=(centre[0], centre[1], 0.0))
        self._ground_plane = scene.add_box(
            "/ground/plane", color=GROUND_COLOUR, dimensions=(size, size, 0.01 * sc.cell_m),
            position=(0.0, 0.0, -0.01 * sc.cell_m), cast_shadow=False)

    def _add_gate(self, i: int, gate: Gate) -> viser.TransformControlsHandle:
        scene = self.server.scene
        name = gizmo_name(i)
        sc = self.scale
        gizmo = scene.add_transform_controls(
            name, scale=GIZMO_PX, fixed=True, position=gate.position,
            wxyz=gate.quaternion_wxyz, disable_axes=True, disable_rotations=True,
            disable_sliders=True, depth_test=False)
        pane: viser.IcosphereHandle | viser.BoxHandle
        if gate.is_sphere and gate.radius_m:  # a waypoint: pass within the sphere, any way
            pane = scene.add_icosphere(f"{name}/sphere", radius=gate.radius_m,
                                       color=GATE_COLOUR, opacity=0.35, cast_shadow=False)
            top = gate.radius_m
        else:
            scene.add_line_segments(f"{name}/frame", gate_outline(gate), GATE_COLOUR,
                                    thickness=GATE_PX, thickness_units="screen")
            scene.add_line_segments(f"{name}/frame/border", gate_outline(gate, gate.border_m),
                                    GATE_COLOUR, thickness=1.0, thickness_units="screen")
            pane = scene.add_box(f"{name}/pane", color=GATE_COLOUR,
                                 dimensions=(0.01 * sc.gate_m, gate.width_m, gate.height_m),
                                 opacity=PANE_OPACITY, cast_shadow=False,
                                 receive_shadow=False)
            a = sc.arrow_m
            scene.add_arrows(f"{name}/arrow", np.array([[[0.0, 0, 0], [a, 0, 0]]]),
                             ARROW_COLOUR, shaft_radius=0.03 * a, head_radius=0.08 * a,
                             head_length=0.2 * a)
            top = gate.height_m / 2.0 + gate.border_m
        scene.add_label(f"{name}/label", gate.name or f"G{i + 1}",
                        position=(0.0, 0.0, top + sc.label_gap_m), anchor="bottom-center")

        def clicked(event: viser.SceneNodePointerEvent[Any], index: int = i) -> None:
            if self.on_gate_clicked is not None:
                self.on_gate_clicked(event.client_id, index)

        pane.on_click(clicked)
        gizmo.on_update(self._moved_callback(i, None))
        return gizmo

    def _moved_callback(self, i: int, client_id: int | None
                        ) -> Callable[[viser.TransformControlsEvent], None]:
        def moved(event: viser.TransformControlsEvent) -> None:
            # viser's thread pool: only post the command (never plan here)
            position = np.array(event.target.position, dtype=float)
            wxyz = np.array(event.target.wxyz, dtype=float)
            with self._lock:
                sel = self._selected.get(client_id) if client_id is not None else None
                if sel is not None and sel.gizmo is event.target:
                    sel.dragging = event.phase != "end"
                self._follow_drag(i, position, wxyz, event.target)
            if event.phase == "start" and self.on_drag_start is not None:
                self.on_drag_start(i)
            self.on_gate_moved(i, position, wxyz)
        return moved

    def _follow_drag(self, i: int, position: FloatArray, wxyz: FloatArray,
                     source: Any) -> None:
        """Gate ``i`` is being dragged by ``source``: its shared gizmo and every other
        browser's variant of it move along (the lock held)."""
        if not np.isfinite(position).all() or not np.isfinite(wxyz).all():
            return
        if i < len(self.gizmos) and self.gizmos[i] is not source:
            self.gizmos[i].position, self.gizmos[i].wxyz = position, wxyz
        for sel in self._selected.values():
            if sel.index == i and sel.gizmo is not source and not sel.dragging:
                sel.gizmo.position, sel.gizmo.wxyz = position, wxyz

    # -- each browser's selection (viser's pool, the planner thread) --

    def select(self, client: viser.ClientHandle, i: int) -> None:
        """Show ``client``'s handles on gate ``i`` (its own variant of the gate's gizmo;
        the others' stay without handles)."""
        with self._lock:
            if not 0 <= i < len(self.gizmos):
                return
            old = self._selected.pop(client.client_id, None)
            if old is not None:
                try:
                    old.gizmo.remove()
                except Exception:  # the client left meanwhile
                    log.debug("removing a gizmo variant failed", exc_info=True)
            shared = self.gizmos[i]
            gizmo = client.scene.add_transform_controls(
                gizmo_name(i), scale=GIZMO_PX, fixed=True, position=shared.position,
                wxyz=shared.wxyz, disable_sliders=True, depth_test=False)
            gizmo.on_update(self._moved_callback(i, client.client_id))
            self._selected[client.client_id] = _Selected(client, i, gizmo)

    def selected(self, client_id: int) -> int | None:
        """The gate ``client_id`` has selected (None: none, or unknown client)."""
        with self._lock:
            sel = self._selected.get(client_id)
            return None if sel is None else sel.index

    def forget(self, client_id: int) -> None:
        """A browser left: drop its selection (its variants went with its connection)."""
        with self._lock:
            self._selected.pop(client_id, None)

    # -- updates (called from the designer's threads) --

    def set_track(self, track: Track) -> None:
        """(Re)draw every gate with its gizmo, the start pose, the obstacles, the arena and the
        ground for ``track``; each browser keeps its selected gate (the last one if it went)."""
        with self._lock:
            scale = SceneScale.of(track)
            rescaled = scale != self.scale or self.ground is None
            self.scale = scale
            if rescaled:
                self._draw_ground(track)
                if self._drone_parts:
                    self._draw_drone()
            for gizmo in self.gizmos:
                gizmo.remove()
            self.gizmos = [self._add_gate(i, gate) for i, gate in enumerate(track.gates)]
            for sel in list(self._selected.values()):
                self.select(sel.client, min(sel.index, len(track.gates) - 1))
        self._draw_environment(track)
        if self._start is not None:
            self._start.remove()
            self._start = None
        start = track.start
        if start is not None:
            a = self.scale.start_axes_m
            self._start = self.server.scene.add_frame(
                "/start", axes_length=a, axes_radius=0.05 * a, position=start.position,
                wxyz=quat_from_euler_zyx(start.yaw_rad, 0.0, 0.0))

    def _draw_environment(self, track: Track) -> None:
        """The obstacles (poles: cylinders from the ground to their top; boxes, turned about z)
        and the arena (a wireframe box)."""
        for handle in self._environment:
            handle.remove()
        scene = self.server.scene
        drawn: list[Any] = []
        for i, obstacle in enumerate(track.obstacles):
            name = f"/obstacles/{i}"
            if isinstance(obstacle, Pole):
                x, y, top = obstacle.position
                drawn.append(scene.add_cylinder(
                    name, radius=obstacle.radius_m, height=top, color=OBSTACLE_COLOUR,
                    position=(x, y, top / 2.0), wxyz=POLE_UP))
            else:
                drawn.append(scene.add_box(
                    name, color=OBSTACLE_COLOUR, dimensions=obstacle.size,
                    position=obstacle.center,
                    wxyz=quat_from_euler_zyx(obstacle.yaw_rad, 0.0, 0.0)))
        if track.arena is not None:
            lo, hi = np.array(track.arena.lower), np.array(track.arena.upper)
            drawn.append(scene.add_box("/arena", color=ARENA_COLOUR,
                                       dimensions=hi - lo,
                                       position=(lo + hi) / 2.0, wireframe=True))
        self._environment = drawn

    def set_spline(self, traj: Trajectory, report: FeasibilityReport | None) -> None:
        """Replace the spline's geometry (same shape every time); new colours (red parts,
        colour by speed) come as a new line (see ``_new_line``)."""
        segs, colours = spline_geometry(traj, report, by_speed=self.colour_by_speed)
        if not np.array_equal(colours, self._spline_colours):
            self.spline = self._new_line("/spline", segs, colours, SPLINE_PX, old=self.spline)
            self._spline_colours = colours
        elif traj is not self._drawn:  # the same colours: the points alone
            self.spline.points = segs  # type: ignore[assignment]  # viser casts to its props' dtype
        self.server.flush()  # send now, not at the end of viser's 1/60 s batching window
        self._drawn = traj

    def set_drone(self, position: FloatArray, wxyz: FloatArray) -> None:
        """Move the drone (world pose) and append the position to the trail ring buffer."""
        p = np.asarray(position, dtype=float)
        if not np.isfinite(p).all():
            return
        self.drone.position = p
        self.drone.wxyz = np.asarray(wxyz, dtype=float)
        self._trail = np.roll(self._trail, -1, axis=0)
        self._trail[-1] = p
        self._trail_len = min(self._trail_len + 1, TRAIL_POINTS)
        if self._trail_len < TRAIL_POINTS:  # not yet full: pad with the oldest real point
            self._trail[: TRAIL_POINTS - self._trail_len] = self._trail[-self._trail_len]
        self.trail.points = polyline_segments(self._trail)  # type: ignore[assignment]  # viser casts to its props' dtype

    def reset_trail(self) -> None:
        """Forget the trail (a restart from the start pose)."""
        self._trail_len = 0

    def set_horizons(self, predicted: FloatArray, reference: FloatArray) -> None:
        """The MPC's predicted positions (blue) and reference (red), each (N, 3) world m;
        hidden when there is none (fewer than 2 points: the LQR has no horizon)."""
        for handle, pts in ((self.predicted, predicted), (self.reference, reference)):
            p = np.asarray(pts, dtype=float).reshape(-1, 3)[:HORIZON_MAX]
            if p.shape[0] >= 2 and np.isfinite(p).all():
                handle.points = polyline_segments(p)  # type: ignore[assignment]  # viser casts to its props' dtype
                if not handle.visible:
                    handle.visible = True
            elif handle.visible:
                handle.visible = False

    def set_flown(self, points: FloatArray, error_m: FloatArray) -> None:
        """The ground-truth overlay: the flown positions (N, 3) world m coloured by their
        position errors (N,) m (resampled to the handle's fixed length)."""
        p, e = resample_polyline(points, error_m, FLOWN_POINTS)
        if not np.isfinite(p).all():
            return
        colours = np.repeat(error_colours(e[:-1])[:, None, :], 2, axis=1)
        self.flown = self._new_line("/flown", polyline_segments(p), colours, FLOWN_PX,
                                    old=self.flown)

    def show_flown(self, on: bool) -> None:
        """Show or hide the ground-truth overlay."""
        self._flown_frame.visible = on

    @property
    def flown_shown(self) -> bool:
        return bool(self._flown_frame.visible)


VIEW_FROM = (-0.38, -0.55, 0.42)  # the first view: from this side of the track, above it
VIEW_ASPECT = 16.0 / 10.0  # the browser window assumed for the first view
PANEL_FRACTION = 0.32  # of the window's width under viser's control panel (on the right)
VIEW_FILL = 0.9  # of the free part of the window the track may fill


def frame_view(points: FloatArray, fov_rad: float, aspect: float = VIEW_ASPECT,
               panel: float = PANEL_FRACTION, fill: float = VIEW_FILL,
               view_from: tuple[float, float, float] = VIEW_FROM
               ) -> tuple[FloatArray, FloatArray]:
    """The camera (position, look-at; world m) nearest the points (N, 3) that still shows
    every one of them in the part of the window left of the panel: looking along
    ``-view_from``, ``fov_rad`` the vertical field of view, ``aspect`` width / height,
    ``panel`` the window's share covered on the right, ``fill`` the share of the free part
    the points may use (the rest is margin). The camera is shifted sideways and up so the
    points' picture sits in the middle of the free part."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    f = -np.asarray(view_from, dtype=float)
    f /= np.linalg.norm(f)
    right = np.cross(f, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    centre = (p.min(axis=0) + p.max(axis=0)) / 2.0
    rel = p - centre
    x, y, depth = rel @ right, rel @ up, rel @ f
    tv = float(np.tan(fov_rad / 2.0))
    th = tv * aspect

    def screen(d: float, a: float, b: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Window coordinates (-1 left / bottom, +1 right / top) seen from distance ``d``
        with the look-at moved by ``a`` right and ``b`` up; and the depths."""
        z = d + depth
        return (x - a) / (z * th), (y - b) / (z * tv), z

    def fits(d: float, a: float, b: float) -> bool:
        u, v, z = screen(d, a, b)
        return bool(np.all(z > 1e-6) and np.all(np.abs(u + panel) <= (1.0 - panel) * fill)
                    and np.all(np.abs(v) <= fill))

    def nearest(a: float, b: float) -> float:
        radius = max(float(np.linalg.norm(rel, axis=1).max()), 0.5)
        lo, hi = 0.0, 4.0 * radius / max(np.sin(min(fov_rad, 2 * np.arctan(th)) / 2.0), 1e-3)
        while not fits(hi, a, b):
            hi *= 2.0
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if fits(mid, a, b) else (mid, hi)
        return hi

    a = b = 0.0
    d = nearest(a, b)
    for _ in range(4):  # centre the picture in the free part, then come closer again
        u, v, _ = screen(d, a, b)
        a += ((u.min() + u.max()) / 2.0 + panel) * d * th
        b += (v.min() + v.max()) / 2.0 * d * tv
        d = nearest(a, b)
    look_at = centre + a * right + b * up
    return look_at - d * f, look_at
