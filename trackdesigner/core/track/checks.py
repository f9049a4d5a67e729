"""Checks of a valid track in words for the user: warnings (a frame in the ground, an obstacle
in an opening), and the mistakes the readers refuse (:func:`check_layout`: a gate outside the
arena, or one an obstacle blocks).

Frames and units: world z-up, the ground at z = 0, metres. A gate's frame is its outer
rectangle (the opening plus ``border_m`` on every side) in the gate's y-z plane, turned by
the gate's orientation; a sphere gate has no frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.track.model import Gate, Obstacle, Pole, Track

GROUND_TOLERANCE_M = 1e-6  # a frame reaching less than this into the ground only touches it


def vertical_reach_m(gate: Gate, grow_m: float = 0.0) -> float:
    """How far (m) ``gate``'s opening, grown by ``grow_m`` on every side, reaches above and
    below its centre along world z, with its pitch and roll (a turn about world z leaves it
    unchanged); for a sphere gate, its radius plus ``grow_m``."""
    if gate.is_sphere:
        return float(gate.radius_m or 0.0) + grow_m
    rot = gate.rotation
    return float(abs(rot[2, 1]) * (0.5 * gate.width_m + grow_m)
                 + abs(rot[2, 2]) * (0.5 * gate.height_m + grow_m))


def frame_bottom_z(gate: Gate) -> float | None:
    """The height (m, world z) of the lowest point of ``gate``'s frame's outer edge, with its
    pitch and roll; None for a sphere gate (no frame)."""
    if gate.is_sphere:
        return None
    return gate.position[2] - vertical_reach_m(gate, gate.border_m)


def _length(x: float) -> str:
    """A length for people: centimetres and up in metres, smaller in millimetres."""
    return f"{x:.2f} m" if x >= 0.005 else f"{x * 1e3:.1f} mm"


def ground_warnings(track: Track) -> tuple[str, ...]:
    """One warning per gate whose frame reaches below the ground, in course order, naming the
    gate (its name, else "gate <n>", its place in the course, 1-based as in crash details)
    and by how much: "the frame of G3 reaches 0.12 m into the ground". Empty when every frame
    is clear."""
    out = []
    for i, gate in enumerate(track.gates):
        bottom = frame_bottom_z(gate)
        if bottom is not None and bottom < -GROUND_TOLERANCE_M:
            label = gate.name if gate.name is not None else f"gate {i + 1}"
            out.append(f"the frame of {label} reaches {_length(-bottom)} into the ground")
    return tuple(out)


# --- mistakes refused on reading: a gate outside the arena, an opening blocked ---------------

ARENA_GATE_MARGIN_M = 0.5  # the advice keeps a gate's centre this far inside (the planner's
# own points, the effective start and the hover, keep the same margin: model.py)
GATE_OBSTACLE_CLEARANCE_M = 0.05  # an obstacle this close to a gate's centre blocks it (less
# than the smallest preset drone's radius, the Crazyflie's 0.056 m)
OPENING_SAMPLES = 11  # the opening is probed on an 11 x 11 grid for obstacles reaching into it
_AXES = "xyz"


def gate_label(track: Track, i: int) -> str:
    """How messages name gate ``i`` (0-based index): its name and its place in the course,
    1-based, e.g. "Gate3 (gate 3)", or "gate 3" when it has no name."""
    name = track.gates[i].name
    return f"{name} (gate {i + 1})" if name is not None else f"gate {i + 1}"


def obstacle_label(track: Track, j: int, path: str | None = None) -> str:
    """How messages name obstacle ``j`` (0-based), by its field ``path`` (default track@1's
    ``obstacles[j]``): "the pole obstacles[0] (at x 6.00, y 4.00 m, radius 0.30 m, top
    5.00 m)" / "the box obstacles[1] (centre ..., size ...)"."""
    o, path = track.obstacles[j], path or f"obstacles[{j}]"
    if isinstance(o, Pole):
        x, y, top = o.position
        return (f"the pole {path} (at x {x:.2f}, y {y:.2f} m, radius {o.radius_m:.2f} m, "
                f"top {top:.2f} m)")
    c, s = o.center, o.size
    return (f"the box {path} (centre {c[0]:.2f}, {c[1]:.2f}, {c[2]:.2f} m, size "
            f"{s[0]:.2f} x {s[1]:.2f} x {s[2]:.2f} m)")


def _default_position_path(i: int) -> str:
    return f"gates[{i}].position"


def _default_arena_bound(side: str, axis: int) -> str:
    return f"arena.{side}[{axis}]"


def _default_obstacle_path(j: int) -> str:
    return f"obstacles[{j}]"


def arena_problem(track: Track, i: int, arena_bound: Callable[[str, int], str]
                  ) -> tuple[int, str] | None:
    """``(axis, reason)`` when gate ``i``'s centre is outside ``track``'s arena (the first
    axis, z first: the ceiling is the usual mistake), else None. ``arena_bound(side, axis)``
    names a bound as the file does (``arena.upper[2]``)."""
    arena = track.arena
    if arena is None:
        return None
    gate = track.gates[i]
    c, m = gate.position, ARENA_GATE_MARGIN_M
    who = gate.name if gate.name is not None else f"gate {i + 1}"
    for k in (2, 0, 1):
        lo, hi = arena.lower[k], arena.upper[k]
        if lo <= c[k] <= hi:
            continue
        above = c[k] > hi
        bound = arena_bound("upper" if above else "lower", k)
        limit = hi if above else lo
        if k == 2:
            face = "ceiling" if above else "floor"
            where = f"{'above' if above else 'below'} the arena's {face} ({bound} = {limit:.2f} m)"
            fix = (f"lower {who} to at most {hi - m:.2f} m or raise the arena's ceiling to "
                   f"at least {c[k] + m:.2f} m" if above else
                   f"raise {who} to at least {lo + m:.2f} m or lower the arena's floor to at "
                   f"most {c[k] - m:.2f} m")
        else:
            a = _AXES[k]
            where = f"outside the arena's wall at {a} = {limit:.2f} m ({bound})"
            fix = (f"move {who} to {a} <= {hi - m:.2f} m or move that wall out to at least "
                   f"{c[k] + m:.2f} m" if above else
                   f"move {who} to {a} >= {lo + m:.2f} m or move that wall out to at most "
                   f"{c[k] - m:.2f} m")
        return k, (f"the centre of {gate_label(track, i)} is at {_AXES[k]} = {c[k]:.2f} m, "
                   f"{where}: a flight through it leaves the arena; {fix}")
    return None


def obstacle_distance_m(obstacle: Obstacle, points: FloatArray) -> FloatArray:
    """Distance (m) of each of ``points`` (world, shape (N, 3)) from ``obstacle``'s solid;
    0 inside it. Shape (N,)."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    if isinstance(obstacle, Pole):
        x, y, top = obstacle.position
        radial = np.maximum(np.hypot(p[:, 0] - x, p[:, 1] - y) - obstacle.radius_m, 0.0)
        vertical = np.maximum(np.maximum(p[:, 2] - top, -p[:, 2]), 0.0)
        return np.hypot(radial, vertical)
    rel = p - np.array(obstacle.center)
    cy, sy = math.cos(obstacle.yaw_rad), math.sin(obstacle.yaw_rad)
    local = np.stack([cy * rel[:, 0] + sy * rel[:, 1], -sy * rel[:, 0] + cy * rel[:, 1],
                      rel[:, 2]], axis=1)
    outside = np.maximum(np.abs(local) - 0.5 * np.array(obstacle.size), 0.0)
    return np.linalg.norm(outside, axis=1)


def opening_points(gate: Gate, n: int = OPENING_SAMPLES) -> FloatArray:
    """An ``n`` x ``n`` grid over a rectangular gate's opening (world, m, shape (n*n, 3));
    a sphere gate: its centre only, shape (1, 3)."""
    if gate.is_sphere:
        return gate.center[None]
    u = np.linspace(-0.5, 0.5, n)
    yy, zz = np.meshgrid(u * gate.width_m, u * gate.height_m)
    rot = gate.rotation
    return (gate.center[None] + yy.reshape(-1, 1) * rot[:, 1][None]
            + zz.reshape(-1, 1) * rot[:, 2][None])


def check_layout(track: Track, *,
                 position_path: Callable[[int], str] = _default_position_path,
                 arena_bound: Callable[[str, int], str] = _default_arena_bound,
                 obstacle_path: Callable[[int], str] = _default_obstacle_path) -> None:
    """Refuse a track no flight can race: a gate whose centre is outside the arena, or whose
    centre an obstacle covers (within ``GATE_OBSTACLE_CLEARANCE_M``). The readers call it
    (a file, an upload, a REST body); the model does not, so an edit may pass through such
    a state. The paths name the fields as the file does (defaults: track@1's).

    Raises:
        InvalidTrackError: at the gate's position, naming the gate, the bound or obstacle and
            what to change.
    """
    for i, gate in enumerate(track.gates):
        problem = arena_problem(track, i, arena_bound)
        if problem is not None:
            axis, reason = problem
            raise InvalidTrackError(f"{position_path(i)}[{axis}]", reason)
        for j, obstacle in enumerate(track.obstacles):
            d = float(obstacle_distance_m(obstacle, gate.center[None])[0])
            if d <= GATE_OBSTACLE_CLEARANCE_M:
                how = "inside" if d == 0.0 else f"{_length(d)} from"
                what = "centre" if gate.is_sphere else "opening's centre"
                raise InvalidTrackError(
                    position_path(i),
                    f"{gate_label(track, i)} is blocked: its {what} is {how} "
                    f"{obstacle_label(track, j, obstacle_path(j))}, so no drone can pass it; "
                    f"move the gate or the obstacle")


def obstacle_warnings(track: Track) -> tuple[str, ...]:
    """One warning per (gate, obstacle) where the obstacle reaches into a rectangular gate's
    opening but leaves its centre free (:func:`check_layout` refuses that), e.g. "the pole
    obstacles[0] (...) reaches into the opening of Gate3 (gate 3)". Empty when none does."""
    out = []
    for i, gate in enumerate(track.gates):
        if gate.is_sphere or not track.obstacles:
            continue
        points = opening_points(gate)
        for j, obstacle in enumerate(track.obstacles):
            if float(obstacle_distance_m(obstacle, points).min()) == 0.0:
                out.append(f"{obstacle_label(track, j)} reaches into the opening of "
                           f"{gate_label(track, i)}")
    return tuple(out)
