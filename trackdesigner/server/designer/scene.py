"""The designer's 3D scene on a ``viser.ViserServer`` (shared by every connected browser).

Frames: the viser world is the track's world frame (z-up, metres); poses are wxyz quaternions
(the track's and viser's order). Scene node names (findable with ``server.scene``):

* ``/ground`` the ground grid and ``/ground/plane`` the ground as a surface (a path below it
  is hidden, as underground); ``/start`` the start pose (a frame); ``/arena`` the flight volume
  (a wireframe box, if the track has one); ``/obstacles/{i}`` the track's poles and boxes;
* ``/gates/G{i}/gizmo`` gate ``i``'s transform gizmo (translate + rotate, its pose IS the gate's
  pose); its children ``frame`` (the opening, line segments in the gate's y-z plane, and the
  outer edge of the frame ``border``; a sphere waypoint is a translucent ``sphere``),
  ``arrow`` (direction of flight, local +x) and ``label`` (the gate's name) move with it in the
  browser without a round trip;
* ``/spline`` the planned trajectory, green (or coloured by speed), red where it breaks
  the vehicle's limits;
* ``/drone`` the quadrotor (children ``body``, ``arms``, ``label``), ``/trail`` its recent
  path;
* ``/mpc/predicted`` (blue arrows) and ``/mpc/reference`` (red): the MPC's horizons.

Every method only assigns to handles; they are called from the designer's threads.
"""

from __future__ import annotations

from collections.abc import Callable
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
ARROW_LENGTH_M = 1.0
SPLINE_PX, GATE_PX = 3.0, 3.0  # line widths in screen pixels: visible from across the track
ARM_M = 0.15
POLE_UP = (1.0, 0.0, 0.0, 0.0)  # viser's cylinder axis is its local z (checked in the browser)

GateMoved = Callable[[int, FloatArray, FloatArray], None]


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


def quad_arms() -> FloatArray:
    """Two crossed arms in the body frame (x forward), shape (2, 2, 3)."""
    a = ARM_M / np.sqrt(2.0)
    return np.array([[[a, a, 0], [-a, -a, 0]], [[a, -a, 0], [-a, a, 0]]], dtype=float)


class DesignerScene:
    """The scene nodes and the methods that update them."""

    def __init__(self, server: viser.ViserServer, track: Track,
                 on_gate_moved: GateMoved,
                 on_drag_start: Callable[[int], None] | None = None) -> None:
        self.server = server
        self.on_gate_moved = on_gate_moved
        self.on_drag_start = on_drag_start  # a browser starts dragging gate i
        scene = server.scene
        lo, hi = track.bounds(10.0)
        centre = (lo + hi) / 2.0
        size = float(max(hi[0] - lo[0], hi[1] - lo[1]))
        self.ground = scene.add_grid("/ground", size, size, plane="xy", cell_size=1.0,
                                     section_size=5.0, position=(centre[0], centre[1], 0.0))
        scene.add_box("/ground/plane", color=GROUND_COLOUR, dimensions=(size, size, 0.002),
                      opacity=0.55, position=(0.0, 0.0, -0.002), cast_shadow=False)
        self._environment: list[Any] = []
        self.gizmos: list[viser.TransformControlsHandle] = []
        self._drawn: Trajectory | None = None
        self.colour_by_speed = False  # the panel's choice: green, or viridis by speed
        self._start: Any = None
        self.set_track(track)
        start = track.start
        self.spline = scene.add_line_segments("/spline", np.zeros((SPLINE_SAMPLES - 1, 2, 3)),
                                              GREEN, thickness=SPLINE_PX, thickness_units="screen")
        p0 = np.array(start.position) if start is not None else track.gate_centres[0]
        self.drone = scene.add_frame("/drone", show_axes=True, axes_length=0.25,
                                     axes_radius=0.012, position=p0)
        scene.add_box("/drone/body", color=(30, 30, 30), dimensions=(0.12, 0.08, 0.04))
        scene.add_line_segments("/drone/arms", quad_arms(), (200, 30, 30), thickness=0.02)
        scene.add_label("/drone/label", "drone", position=(0.0, 0.0, 0.25),
                        anchor="bottom-center")  # findable from across the track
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

    def _add_gate(self, i: int, gate: Gate) -> viser.TransformControlsHandle:
        scene = self.server.scene
        name = gizmo_name(i)
        size = 2.0 * gate.radius_m if gate.is_sphere and gate.radius_m else max(gate.width_m,
                                                                                 gate.height_m)
        gizmo = scene.add_transform_controls(
            name, scale=size * 0.8, position=gate.position,
            wxyz=gate.quaternion_wxyz, disable_sliders=True, depth_test=False)
        if gate.is_sphere and gate.radius_m:  # a waypoint: pass within the sphere, any way
            scene.add_icosphere(f"{name}/sphere", radius=gate.radius_m, color=GATE_COLOUR,
                                opacity=0.35, cast_shadow=False)
            top = gate.radius_m
        else:
            scene.add_line_segments(f"{name}/frame", gate_outline(gate), GATE_COLOUR,
                                    thickness=GATE_PX, thickness_units="screen")
            scene.add_line_segments(f"{name}/frame/border", gate_outline(gate, gate.border_m),
                                    GATE_COLOUR, thickness=1.0, thickness_units="screen")
            scene.add_arrows(f"{name}/arrow",
                             np.array([[[0.0, 0, 0], [ARROW_LENGTH_M, 0, 0]]]),
                             ARROW_COLOUR, shaft_radius=0.03, head_radius=0.08,
                             head_length=0.2)
            top = gate.height_m / 2.0 + gate.border_m
        scene.add_label(f"{name}/label", gate.name or f"G{i}",
                        position=(0.0, 0.0, top + 0.3), anchor="bottom-center")

        def moved(event: viser.TransformControlsEvent, index: int = i) -> None:
            # viser's thread pool: only post the command (never plan here)
            if event.phase == "start" and self.on_drag_start is not None:
                self.on_drag_start(index)
            self.on_gate_moved(index, np.array(event.target.position, dtype=float),
                               np.array(event.target.wxyz, dtype=float))

        gizmo.on_update(moved)
        return gizmo

    # -- updates (called from the designer's threads) --

    def set_track(self, track: Track) -> None:
        """(Re)draw every gate with its gizmo, the start pose, the obstacles and the arena,
        for ``track``."""
        for gizmo in self.gizmos:
            gizmo.remove()
        self.gizmos = [self._add_gate(i, gate) for i, gate in enumerate(track.gates)]
        self._draw_environment(track)
        if self._start is not None:
            self._start.remove()
            self._start = None
        start = track.start
        if start is not None:
            self._start = self.server.scene.add_frame(
                "/start", axes_length=0.6, axes_radius=0.03, position=start.position,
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

    def set_gate_poses(self, track: Track) -> None:
        """Move the gizmos to the track's gate poses (not while a browser drags them)."""
        for gizmo, gate in zip(self.gizmos, track.gates, strict=True):
            gizmo.position = gate.position
            gizmo.wxyz = gate.quaternion_wxyz

    def set_spline(self, traj: Trajectory, report: FeasibilityReport | None) -> None:
        """Replace the spline's geometry (same shape every time)."""
        segs, colours = spline_geometry(traj, report, by_speed=self.colour_by_speed)
        with self.server.atomic():
            if traj is not self._drawn:  # the same trajectory, checked: colours only
                self.spline.points = segs  # type: ignore[assignment]  # viser casts to its props' dtype
            self.spline.colors = colours  # type: ignore[assignment]  # viser casts to its props' dtype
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
        """The MPC's predicted positions (blue) and reference (red), each (N, 3) world m."""
        for handle, pts in ((self.predicted, predicted), (self.reference, reference)):
            p = np.asarray(pts, dtype=float).reshape(-1, 3)[:HORIZON_MAX]
            if p.shape[0] >= 2 and np.isfinite(p).all():
                handle.points = polyline_segments(p)  # type: ignore[assignment]  # viser casts to its props' dtype
