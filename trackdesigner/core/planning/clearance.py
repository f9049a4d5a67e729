"""Geometric clearance of a trajectory: the drone sphere against the ground, the arena, every
gate's frame and every obstacle, in continuous time.

Frames and units: world z up, the ground at z = 0, metres, seconds. The drone is a sphere of
radius ``r`` (``ClearanceConfig.drone_radius_m``) around the reference position; a plan is
flyable when every body keeps a *clearance* (distance from the sphere's centre) of at least
``R = r + margin``. Clearances, positive outside a body and negative inside:

* ground: ``z``.
* arena (``Track.arena``, optional): the distance to the nearest wall or ceiling from inside,
  ``min(x - lo_x, hi_x - x, y - lo_y, hi_y - y, hi_z - z)``; its floor is the ground (as for
  the referee). A track without an arena has the referee's bounds instead: the box of its
  gates and start, widened by ``TRACK_BOUNDS_MARGIN_M``. A start closer than ``R`` to a wall
  gets the ground's take-off rule for the walls; a gate closer than ``R`` to a wall (which the
  path must pass through) lowers the walls' requirement to that gate's clearance.
* gate frame (every rectangle gate; a sphere gate has none): the Chebyshev (L-infinity)
  distance, in the gate's frame, to its four bars, the slab ``|x| <= depth/2`` times the
  outer rectangle (half size + ``border_m``) minus the opening. ``clearance < R`` is exactly
  the referee's box-expanded rule with ``r`` replaced by ``R``: ``|x| <= depth/2 + R`` and
  inside the outer rectangle grown by ``R`` but outside the opening shrunk by ``R``.
* pole: the Euclidean distance to the solid cylinder from z = 0 to its top.
* box: the Euclidean distance to the box (yawed about world z).

Every clearance is 1-Lipschitz in the position, which makes the sampling rule sound.

Take-off: when the track has a start pose closer than ``R`` to the ground (it "rests on the
ground"), the ground is waived from t = 0 until the reference first reaches ``z = R`` or the
take-off segment (the first one) ends, whichever is earlier. While waived, only a descent
below the start's height counts (clearance ``R + z - z_start``).

Sampling (continuous time): each quarter of a segment gets a speed bound ``v_max`` (the
largest Bernstein control point of its velocity there, an upper bound by the convex-hull
property) and is sampled with a time step ``<= s / v_max``, so consecutive samples are at most
``s = sample_fraction * margin`` apart in space (1.25 cm by default). As every clearance is
1-Lipschitz, each position with clearance below ``R - s`` lies within ``s`` of a sample with
clearance below ``R``: no contact deeper than ``s`` slips between samples, in particular no
touch of the sphere of radius ``r`` itself (``s < margin``). To stay cheap the samples come in
chunks of ``CHUNK_SAMPLES`` steps, and a chunk is sampled against a body only if the clearance
at its midpoint is below ``R`` plus the chunk's half length bound (the chunk lies in that ball).
Each run of samples below ``R`` is one violation; its start and end are refined by bisection
on the clearance between the last clear and the first violating sample.

A violation's ``worst_value`` is the smallest clearance among its samples (m; the height
above the floor during a take-off waiver), ``limit`` is ``R``; the penetration depth is
``limit - worst_value``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from math import comb

import numpy as np

from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.planning.feasibility import Violation, ViolationKind
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.track.model import TRACK_BOUNDS_MARGIN_M, Box, Pole, Track

CHUNK_SAMPLES = 32  # sample steps per broad-phase chunk
PIECES = 4  # speed bounds on quarters of every segment (tighter than one per segment)
MAX_CHUNKS = 2_000_000  # about 800 km of path at the default spacing
BISECT_STEPS = 16  # boundary times to 1.5e-5 of a sample step
GOLDEN_STEPS = 24  # the worst clearance's time to 1e-5 of a sample step
_WAIVER_TOL_M = 1e-6  # a take-off may not sink below its start by more than this
NEAR_WALL_TOLERANCE = 0.1  # of the margin: how much nearer than a near-wall gate a path may go

# (points (..., 3), times (...), object index (...)) -> clearance (...), metres
Clearance = Callable[[FloatArray, FloatArray, np.ndarray], FloatArray]


@dataclass(frozen=True)
class ClearanceConfig:
    """Geometry of the clearance check (metres).

    Attributes:
        drone_radius_m: Radius ``r`` of the sphere around the drone's centre.
        margin_m: Extra clearance required beyond ``r`` (> 0; sets the sample spacing).
        frame_depth_m: Thickness of every gate frame along its axis (the referee's default).
        sample_fraction: Sample spacing in space as a fraction of ``margin_m`` (0 < f <= 1).
    """

    drone_radius_m: float = 0.15
    margin_m: float = 0.05
    frame_depth_m: float = 0.05
    sample_fraction: float = 0.25

    def __post_init__(self) -> None:
        for name in ("drone_radius_m", "margin_m", "frame_depth_m", "sample_fraction"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float | np.number):
                raise InvalidOptionError(f"{name} must be a number, got {type(value).__name__}")
            v = float(value)
            if not math.isfinite(v) or not 0.0 <= v <= 1.0e3:
                raise InvalidOptionError(f"{name} must be finite and within 0-1000, got {v}")
            object.__setattr__(self, name, v)
        if self.margin_m <= 0.0:
            raise InvalidOptionError(f"margin_m must be > 0, got {self.margin_m:g}")
        if not 0.0 < self.sample_fraction <= 1.0:
            raise InvalidOptionError(f"sample_fraction must be in (0, 1], got "
                                     f"{self.sample_fraction:g}")

    @property
    def required_m(self) -> float:
        """The clearance every body must keep from the drone's centre, ``r + margin``."""
        return self.drone_radius_m + self.margin_m

    @property
    def spacing_m(self) -> float:
        """The largest distance in space between consecutive samples."""
        return self.sample_fraction * self.margin_m


# ---------------------------------------------------------------------------------------------
# Pure geometry: clearances of points from bodies given as arrays (all broadcast together).


def gate_local(points: FloatArray, centres: FloatArray, rotations: FloatArray) -> FloatArray:
    """Gate coordinates ``R.T @ (p - c)`` of ``points`` (..., 3) for gates with centres (..., 3)
    and gate -> world rotations (..., 3, 3), broadcast together: shape (..., 3)."""
    d = points - centres
    return np.einsum("...ij,...i->...j", rotations, d)


def frame_clearance(local: FloatArray, half_opening: FloatArray, border: FloatArray | float,
                    half_depth: FloatArray | float) -> FloatArray:
    """Chebyshev signed distance from gate-local points (..., 3) to the frame bars: the slab
    ``|x| <= half_depth`` times the rectangle of half size ``half_opening + border`` minus the
    opening of half size ``half_opening`` (..., 2). Negative inside a bar."""
    ax = np.abs(local[..., 0]) - half_depth
    ay, az = np.abs(local[..., 1]), np.abs(local[..., 2])
    w, h = half_opening[..., 0], half_opening[..., 1]
    half_b = 0.5 * np.asarray(border)
    top_bottom = np.maximum(np.maximum(ax, ay - (w + 2 * half_b)), np.abs(az - (h + half_b))
                            - half_b)
    sides = np.maximum(np.maximum(ax, np.abs(ay - (w + half_b)) - half_b), az - (h + 2 * half_b))
    out: FloatArray = np.minimum(top_bottom, sides)
    return out


def _rounded(q: FloatArray) -> FloatArray:
    """Euclidean signed distance from per-axis excesses ``q`` (..., k) = |p| - half sizes."""
    outside = np.sqrt(np.sum(np.square(np.maximum(q, 0.0)), axis=-1))
    out: FloatArray = outside + np.minimum(np.max(q, axis=-1), 0.0)
    return out


def pole_clearance(points: FloatArray, axis_xy: FloatArray, top_z: FloatArray | float,
                   radius: FloatArray | float) -> FloatArray:
    """Euclidean signed distance from ``points`` (..., 3) to vertical solid cylinders with axis
    at ``axis_xy`` (..., 2), from z = 0 to ``top_z``, of radius ``radius``."""
    radial = np.hypot(points[..., 0] - axis_xy[..., 0], points[..., 1] - axis_xy[..., 1])
    half = 0.5 * np.asarray(top_z)
    q = np.stack(np.broadcast_arrays(radial - radius, np.abs(points[..., 2] - half) - half),
                 axis=-1)
    return _rounded(q)


def box_clearance(points: FloatArray, centres: FloatArray, sizes: FloatArray,
                  yaw_rad: FloatArray | float) -> FloatArray:
    """Euclidean signed distance from ``points`` (..., 3) to boxes with ``centres`` (..., 3),
    edge lengths ``sizes`` (..., 3) along their own axes, turned by ``yaw_rad`` about z."""
    d = points - centres
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    local = np.stack(np.broadcast_arrays(c * d[..., 0] + s * d[..., 1],
                                         -s * d[..., 0] + c * d[..., 1], d[..., 2]), axis=-1)
    return _rounded(np.abs(local) - 0.5 * sizes)


def arena_clearance(points: FloatArray, lower: FloatArray, upper: FloatArray) -> FloatArray:
    """Distance from ``points`` (..., 3) inside an axis-aligned box to its nearest wall or
    ceiling (negative outside); its floor is not included (the ground is checked instead)."""
    out: FloatArray = np.minimum(np.min(np.minimum(points[..., :2] - lower[:2],
                                                   upper[:2] - points[..., :2]), axis=-1),
                                 upper[2] - points[..., 2])
    return out


def speed_bounds(traj: Trajectory, pieces: int = 1) -> FloatArray:
    """Upper bounds of the speed (m/s) on ``pieces`` equal parts of every segment, shape
    (S, pieces): the largest norm of the Bernstein control points of the velocity on each part
    (convex-hull property), from the velocity at ``degree`` equispaced points of the part
    (exact for a polynomial), widened by 1e-9 relative for rounding."""
    m = traj.degree - 1  # velocity degree
    if m < 1:  # a constant velocity (degree 1) or none
        speed = (np.linalg.norm(traj.coefficients[..., 1], axis=-1) if m == 0
                 else np.zeros(traj.n_segments))
        return np.repeat(speed[:, None], pieces, axis=1)
    u = np.linspace(0.0, 1.0, m + 1)
    collocation = np.array([[comb(m, k) * x**k * (1.0 - x) ** (m - k) for k in range(m + 1)]
                            for x in u])
    part = traj.durations_s[:, None] / pieces
    t = (traj.segment_start_times_s[:, None, None]
         + part[..., None] * (np.arange(pieces)[None, :, None] + u[None, None, :]))
    seg, _ = np.broadcast_arrays(np.arange(traj.n_segments)[:, None, None], t)
    vel = _velocity_in_segments(traj, seg, t)  # (S, pieces, m+1, 3)
    control = np.einsum("kj,spja->spka", np.linalg.inv(collocation), vel)
    out: FloatArray = np.sqrt(np.einsum("spka,spka->spk", control, control)).max(axis=-1)
    return out * (1.0 + 1e-9)


def _velocity_in_segments(traj: Trajectory, seg: np.ndarray, t: FloatArray) -> FloatArray:
    """Velocity (..., 3) at absolute times ``t`` on the given segments' polynomials (the
    right end of a segment on its own polynomial, not the next one's)."""
    tau = t - traj.segment_start_times_s[seg]
    n = traj.degree + 1
    vel = traj.coefficients[..., 1:] * np.arange(1, n)  # (S, 3, n-1)
    powers = tau[..., None] ** np.arange(n - 1)
    out: FloatArray = np.einsum("...aj,...j->...a", vel[seg], powers)
    return out


# ---------------------------------------------------------------------------------------------
# The bodies of a track.


@dataclass(frozen=True)
class _Bodies:
    """One class of bodies: its clearance function, per-body report fields and, where the
    clearance is modified (a take-off waiver), the plain distance reported as the worst."""

    kind: ViolationKind
    clearance: Clearance
    gate: tuple[int | None, ...]
    name: tuple[str | None, ...]
    obstacle: tuple[int | None, ...]
    obstacle_kind: tuple[str | None, ...]
    distance: Clearance | None = None
    spheres: tuple[FloatArray, FloatArray] | None = None  # (centres (n, 3), radii (n,))

    @property
    def n(self) -> int:
        return len(self.gate)


def _height(floor_z: float) -> Clearance:
    """Height above a floor at ``floor_z``."""
    def height(p: FloatArray, t: FloatArray, _j: np.ndarray) -> FloatArray:
        out: FloatArray = p[..., 2] - floor_z
        return out
    return height


def _floor_clearance(floor_z: float, waiver: tuple[float, float] | None,
                     required: float) -> Clearance:
    """Clearance ``z - floor_z``, or during the take-off waiver (end time, start z)
    ``required + z - z_start``: only sinking below the start counts."""
    def clearance(p: FloatArray, t: FloatArray, _j: np.ndarray) -> FloatArray:
        z = p[..., 2]
        if waiver is None:
            return z - floor_z
        t_end, z_start = waiver
        waived = required + (z - z_start) + _WAIVER_TOL_M
        out: FloatArray = np.where(t < t_end, np.maximum(waived, z - floor_z), z - floor_z)
        return out
    return clearance


def _first_segment(traj: Trajectory, v_bound: FloatArray) -> tuple[float, float]:
    """The take-off segment's duration (all its pieces: a repaired or race line's first
    segment is several polynomials) and a bound on its speed (``v_bound``: per piece)."""
    pieces = traj.pieces[0] if traj.pieces is not None else 1
    return float(traj.segment_durations_s[0]), float(np.max(np.asarray(v_bound)[:pieces]))


def _takeoff_waiver(track: Track, traj: Trajectory, floor_z: float, required: float,
                    v_bound: FloatArray, spacing: float) -> tuple[float, float] | None:
    """(end time, start z) of the take-off waiver over a floor at ``floor_z``, or None when the
    start does not rest on it (see the module docstring)."""
    if track.start is None:
        return None
    z_start = float(track.start.position[2])
    if z_start - floor_z >= required:
        return None
    t_seg, v_max = _first_segment(traj, v_bound)
    n = max(2, math.ceil(t_seg * v_max / spacing) + 1)
    t = np.linspace(0.0, t_seg, n)
    high = traj.evaluate(t)[:, 2] - floor_z >= required
    if not high.any():
        return t_seg, z_start
    k = int(np.argmax(high))
    if k == 0:
        return 0.0, z_start
    lo, hi = float(t[k - 1]), float(t[k])
    for _ in range(BISECT_STEPS):
        mid = 0.5 * (lo + hi)
        if float(traj.evaluate(mid)[2]) - floor_z >= required:
            hi = mid
        else:
            lo = mid
    return hi, z_start


def _offset_walls(lower: FloatArray, upper: FloatArray, slack: float) -> Clearance:
    """The walls' clearance plus ``slack``."""
    def walls(p: FloatArray, t: FloatArray, _j: np.ndarray) -> FloatArray:
        out: FloatArray = arena_clearance(p, lower, upper) + slack
        return out
    return walls


def _start_waiver(track: Track, traj: Trajectory, lower: FloatArray, upper: FloatArray,
                  required: float, v_bound: FloatArray, spacing: float,
                  slack: float = 0.0) -> Clearance:
    """The walls' clearance (plus ``slack``: what a gate placed near a wall waives), with the
    take-off rule of the ground applied to a start closer than ``required`` to a wall (a
    published start 0.1 m inside a safety box): until the path first keeps ``required`` from
    the walls (or the first segment ends), only coming closer than the start counts."""
    plain = _offset_walls(lower, upper, slack)
    if track.start is None:
        return plain
    c_start = float(arena_clearance(np.array(track.start.position), lower, upper)) + slack
    if c_start >= required:
        return plain
    t_seg, v_max = _first_segment(traj, v_bound)
    n = max(2, math.ceil(t_seg * v_max / spacing) + 1)
    t = np.linspace(0.0, t_seg, n)
    far = arena_clearance(traj.evaluate(t), lower, upper) >= required
    t_end = float(t[int(np.argmax(far))]) if far.any() else t_seg

    def waived(p: FloatArray, t: FloatArray, _j: np.ndarray) -> FloatArray:
        c = arena_clearance(p, lower, upper) + slack
        out: FloatArray = np.where(t < t_end, np.maximum(c, required + c - c_start
                                                         + _WAIVER_TOL_M), c)
        return out
    return waived


def flight_volume(track: Track) -> tuple[FloatArray, FloatArray]:
    """The walls' box (lower, upper), shape (3,) each: the arena, or without one the referee's
    bounds (the track's box widened by ``TRACK_BOUNDS_MARGIN_M``); its floor is the ground's
    body, not a wall."""
    if track.arena is not None:
        return np.array(track.arena.lower), np.array(track.arena.upper)
    return track.bounds(TRACK_BOUNDS_MARGIN_M)


def nearest_gate_to_walls(track: Track, lower: FloatArray, upper: FloatArray) -> float | None:
    """The smallest clearance from the walls of a passage's gate centre inside them (m), or
    None without one inside (a gate outside the walls is the track's error: reported)."""
    near = arena_clearance(track.gate_centres[track.passage_array], lower, upper)
    near = near[near >= 0.0]
    return float(near.min()) if near.size else None


def _track_bodies(track: Track, traj: Trajectory | None, config: ClearanceConfig,
                  v_bound: FloatArray | None) -> list[_Bodies]:
    """The bodies of ``track``; ``traj`` (and its speed bounds ``v_bound``) sets the take-off
    waivers, None: no waivers (the plain geometry)."""
    required, spacing = config.required_m, config.spacing_m
    waiver = (_takeoff_waiver(track, traj, 0.0, required, v_bound, spacing)
              if traj is not None and v_bound is not None else None)
    bodies = [_Bodies(ViolationKind.GROUND, _floor_clearance(0.0, waiver, required),
                      (None,), (None,), (None,), (None,), _height(0.0))]
    lower, upper = flight_volume(track)
    # A gate the track itself puts closer than R to a wall: the walls ask only for that gate's
    # clearance (the path must pass its centre; IROS 2022 has a gate 0.10 m inside its box),
    # less a tenth of the margin (a path leaving such a gate, or braking after it, cannot keep
    # exactly its clearance at once).
    near = nearest_gate_to_walls(track, lower, upper)
    slack = (required - near + NEAR_WALL_TOLERANCE * config.margin_m
             if near is not None and near < required else 0.0)
    walls = (_start_waiver(track, traj, lower, upper, required, v_bound, spacing, slack)
             if traj is not None and v_bound is not None
             else _offset_walls(lower, upper, slack))
    bodies.append(_Bodies(ViolationKind.ARENA, walls, (None,), (None,), (None,), (None,),
                          lambda p, t, j: arena_clearance(p, lower, upper)))
    framed = [i for i, g in enumerate(track.gates) if not g.is_sphere]
    if framed:
        idx = np.array(framed)
        centres, rotations = track.gate_centres[idx], track.gate_rotations[idx]
        half_open, borders = track.gate_sizes[idx] / 2.0, track.gate_borders[idx]
        half_depth = config.frame_depth_m / 2.0

        def frames(p: FloatArray, t: FloatArray, j: np.ndarray) -> FloatArray:
            local = gate_local(p, centres[j], rotations[j])
            return frame_clearance(local, half_open[j], borders[j], half_depth)

        names = tuple(track.gates[i].name or f"gate {i + 1}" for i in framed)  # 1-based
        outer = half_open + borders[:, None]
        radii = np.sqrt(np.sum(outer**2, axis=1) + half_depth**2)
        bodies.append(_Bodies(ViolationKind.GATE_FRAME, frames, tuple(framed), names,
                              (None,) * len(framed), (None,) * len(framed),
                              spheres=(centres, radii)))
    poles = [(i, o) for i, o in enumerate(track.obstacles) if isinstance(o, Pole)]
    if poles:
        pole_xy = np.array([o.position[:2] for _, o in poles])
        pole_top = np.array([o.position[2] for _, o in poles])
        pole_r = np.array([o.radius_m for _, o in poles])
        bodies.append(_Bodies(
            ViolationKind.OBSTACLE,
            lambda p, t, j: pole_clearance(p, pole_xy[j], pole_top[j], pole_r[j]),
            (None,) * len(poles), (None,) * len(poles), tuple(i for i, _ in poles),
            ("pole",) * len(poles)))
    boxes = [(i, o) for i, o in enumerate(track.obstacles) if isinstance(o, Box)]
    if boxes:
        box_c = np.array([o.center for _, o in boxes])
        box_s = np.array([o.size for _, o in boxes])
        box_yaw = np.array([o.yaw_rad for _, o in boxes])
        bodies.append(_Bodies(
            ViolationKind.OBSTACLE,
            lambda p, t, j: box_clearance(p, box_c[j], box_s[j], box_yaw[j]),
            (None,) * len(boxes), (None,) * len(boxes), tuple(i for i, _ in boxes),
            ("box",) * len(boxes)))
    return bodies


# ---------------------------------------------------------------------------------------------
# The check.


def check_clearance(track: Track, traj: Trajectory,
                    config: ClearanceConfig | None = None) -> list[Violation]:
    """Every interval where the drone sphere comes closer than ``r + margin`` to the ground,
    the arena's walls, a gate's frame or an obstacle, sorted by start time (see the module
    docstring for the geometry, the take-off rule and the sampling guarantee)."""
    config = config if config is not None else ClearanceConfig()
    required, spacing = config.required_m, config.spacing_m
    bounds = speed_bounds(traj, PIECES)  # (S, PIECES)
    bodies = _track_bodies(track, traj, config, bounds.max(axis=1))

    # Chunks: every piece (a PIECES-th of a segment) split into chunks of K sample steps, each
    # step <= spacing / (the piece's speed bound).
    k_steps = CHUNK_SAMPLES
    piece_len = np.repeat(traj.durations_s / PIECES, PIECES)
    piece_t0 = (np.repeat(traj.segment_start_times_s, PIECES)
                + piece_len * np.tile(np.arange(PIECES), traj.n_segments))
    v_bound = bounds.ravel()
    n_chunks = np.maximum(1, np.ceil(piece_len * v_bound / (spacing * k_steps))).astype(np.int64)
    total = int(n_chunks.sum())
    if total > MAX_CHUNKS:
        raise InvalidOptionError(f"the trajectory is too long for the clearance check at "
                                 f"{spacing:g} m spacing ({total} chunks, max {MAX_CHUNKS})")
    chunk_piece = np.repeat(np.arange(v_bound.size), n_chunks)
    chunk_seg = chunk_piece // PIECES
    first_chunk = np.concatenate(([0], np.cumsum(n_chunks)[:-1]))
    chunk_len = piece_len[chunk_piece] / n_chunks[chunk_piece]
    chunk_t0 = piece_t0[chunk_piece] + (np.arange(total) - first_chunk[chunk_piece]) * chunk_len
    rho = 0.5 * chunk_len * v_bound[chunk_piece]  # the chunk lies within rho of its midpoint
    t_mid = chunk_t0 + 0.5 * chunk_len
    p_mid = traj.evaluate(t_mid)

    # Broad phase: (chunk, body) pairs that may come closer than required.
    pairs: list[tuple[int, np.ndarray, np.ndarray]] = []  # (class, chunk, body)
    for b, body in enumerate(bodies):
        reach = required + rho[:, None]
        if body.spheres is None:
            j = np.arange(body.n)
            d = body.clearance(p_mid[:, None, :], t_mid[:, None], j[None, :])
            c_idx, j_idx = np.nonzero(d < reach)
        else:
            # Bounding spheres first: the Chebyshev clearance is at least the Euclidean
            # distance to a body's bounding sphere over sqrt(3); only pairs that may be
            # close get the exact (rotated) clearance.
            centres, radii = body.spheres
            gap = np.linalg.norm(p_mid[:, None, :] - centres[None], axis=-1) - radii[None]
            c_idx, j_idx = np.nonzero(gap < math.sqrt(3.0) * reach)
            if c_idx.size:
                d = body.clearance(p_mid[c_idx], t_mid[c_idx], j_idx)
                close = d < reach[c_idx, 0]
                c_idx, j_idx = c_idx[close], j_idx[close]
        if c_idx.size:
            pairs.append((b, c_idx, j_idx))
    if not pairs:
        return []

    # Dense samples of the candidate chunks (each chunk evaluated once).
    chunks = np.unique(np.concatenate([c for _, c, _ in pairs]))
    times = chunk_t0[chunks, None] + chunk_len[chunks, None] * (np.arange(k_steps + 1)
                                                                / k_steps)
    times[:, -1] = chunk_t0[chunks] + chunk_len[chunks]
    pos = traj.evaluate(times)
    found: list[_Found] = []
    for b, c_idx, j_idx in pairs:
        body = bodies[b]
        order = np.lexsort((c_idx, j_idx))
        c_idx, j_idx = c_idx[order], j_idx[order]
        rows = np.searchsorted(chunks, c_idx)
        t = times[rows]
        p = pos[rows]
        d = body.clearance(p, t, j_idx[:, None])
        dist = d if body.distance is None else body.distance(p, t, j_idx[:, None])
        runs = _runs(b, required, c_idx, j_idx, t, d, dist, chunk_seg)
        if runs is not None:
            found.append(runs)
    if not found:
        return []
    return _violations(traj, bodies, required, _Found.join(found))


@dataclass(frozen=True)
class _Found:
    """Runs of violating samples, one entry each: body class and index, segment of the worst
    sample, the samples around the start and the end, the worst sample and the step."""

    cls: np.ndarray
    j: np.ndarray
    seg: np.ndarray
    t_prev: FloatArray  # the last clear sample before the run (if prev_ok)
    t_first: FloatArray
    prev_ok: np.ndarray
    t_next: FloatArray  # the first clear sample after it (if next_ok)
    t_last: FloatArray
    next_ok: np.ndarray
    t_worst: FloatArray
    d_worst: FloatArray
    step: FloatArray

    @staticmethod
    def join(parts: list[_Found]) -> _Found:
        names = _Found.__dataclass_fields__
        return _Found(**{k: np.concatenate([getattr(p, k) for p in parts]) for k in names})


def _runs(cls: int, required: float, c_idx: np.ndarray, j_idx: np.ndarray, t: FloatArray,
          d: FloatArray, dist: FloatArray, chunk_seg: np.ndarray) -> _Found | None:
    """Runs of one body class from dense rows (one per (chunk, body) pair, sorted by body then
    chunk): samples whose clearance ``d`` is below ``required``, joined across consecutive
    chunks; the worst is the smallest ``dist`` (the plain distance)."""
    bad = d < required
    if not bad.any():
        return None
    n_rows, width = d.shape
    # A leading column per row: a copy of its first sample when the row continues the previous
    # one (same body, next chunk: the shared end sample), else a clear separator.
    cont = np.zeros(n_rows, dtype=bool)
    cont[1:] = (j_idx[1:] == j_idx[:-1]) & (c_idx[1:] == c_idx[:-1] + 1)
    lead_bad = np.where(cont, bad[:, 0], False)
    flat_bad = np.hstack([lead_bad[:, None], bad]).ravel()
    flat_t = np.hstack([t[:, :1], t]).ravel()
    flat_d = np.hstack([np.where(cont, dist[:, 0], np.inf)[:, None], dist]).ravel()
    flat_row = np.repeat(np.arange(n_rows), width + 1)
    edges = np.diff(np.concatenate(([0], flat_bad.astype(np.int8), [0])))
    firsts = np.flatnonzero(edges == 1)
    lasts = np.flatnonzero(edges == -1) - 1
    worst = np.array([f + int(np.argmin(flat_d[f:la + 1])) for f, la in zip(firsts, lasts,
                                                                              strict=True)])
    # The neighbouring clear samples; a separator has none (the chunk before or after is clear
    # by the broad phase, so the run starts or ends at this row's first or last sample).
    n_flat = flat_bad.size
    next_idx = np.minimum(lasts + 1, n_flat - 1)
    rows_w = flat_row[worst]
    return _Found(
        cls=np.full(firsts.size, cls), j=j_idx[flat_row[firsts]], seg=chunk_seg[c_idx[rows_w]],
        t_prev=flat_t[np.maximum(firsts - 1, 0)], t_first=flat_t[firsts],
        prev_ok=(firsts % (width + 1) != 0) & (firsts > 0),
        t_next=flat_t[next_idx], t_last=flat_t[lasts],
        next_ok=(lasts + 1 < n_flat) & (next_idx % (width + 1) != 0),
        t_worst=flat_t[worst], d_worst=flat_d[worst], step=t[rows_w, 1] - t[rows_w, 0])


def _clearances(traj: Trajectory, bodies: list[_Bodies], cls: np.ndarray, j: np.ndarray,
                t: FloatArray, *, plain: bool) -> FloatArray:
    """Clearance (or with ``plain`` the plain distance) of body ``(cls, j)`` at times ``t``."""
    p = traj.evaluate(t)
    out = np.empty(t.shape)
    for b in np.unique(cls):
        body = bodies[int(b)]
        fn = body.distance if plain and body.distance is not None else body.clearance
        m = cls == b
        out[m] = fn(p[m], t[m], j[m])
    return out


def _violations(traj: Trajectory, bodies: list[_Bodies], required: float,
                f: _Found) -> list[Violation]:
    """The runs as Violations: start and end refined by bisection on the clearance, the worst
    distance by a golden-section search over one sample step either side of the worst
    sample (all runs at once)."""
    cls2, j2 = np.concatenate([f.cls, f.cls]), np.concatenate([f.j, f.j])
    refine = np.concatenate([f.prev_ok, f.next_ok])
    bad_t = np.concatenate([f.t_first, f.t_last])
    lo = np.where(refine, np.concatenate([f.t_prev, f.t_next]), bad_t)  # clear
    hi = bad_t.copy()  # violating
    for _ in range(BISECT_STEPS if refine.any() else 0):
        mid = 0.5 * (lo + hi)
        bad = _clearances(traj, bodies, cls2, j2, mid, plain=False) < required
        lo, hi = np.where(bad, lo, mid), np.where(bad, mid, hi)
    ends = np.where(refine, 0.5 * (lo + hi), bad_t)
    n = f.cls.size
    g = (math.sqrt(5.0) - 1.0) / 2.0
    lo, hi = f.t_worst - f.step, f.t_worst + f.step
    for _ in range(GOLDEN_STEPS):
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        d2 = _clearances(traj, bodies, cls2, j2, np.concatenate([a, b]), plain=True)
        left = d2[:n] < d2[n:]
        lo, hi = np.where(left, lo, a), np.where(left, b, hi)
    mid = 0.5 * (lo + hi)
    lowest = np.minimum(f.d_worst, _clearances(traj, bodies, f.cls, f.j, mid, plain=True))
    out = []
    for k in range(n):
        body, jj = bodies[int(f.cls[k])], int(f.j[k])
        out.append(Violation(
            kind=body.kind, t_start_s=float(ends[k]), t_end_s=float(ends[n + k]),
            segment=int(traj.segment_of_piece[f.seg[k]]), worst_value=float(lowest[k]),
            limit=required, units="m",
            gate=body.gate[jj], name=body.name[jj], obstacle=body.obstacle[jj],
            obstacle_kind=body.obstacle_kind[jj]))
    out.sort(key=lambda v: (v.t_start_s, v.kind.value, v.gate or 0, v.obstacle or 0))
    return out


STATIC_CHUNK = 8192  # points per block of static_clearance (bounds its memory)


def static_clearance(track: Track, points: FloatArray, config: ClearanceConfig) -> FloatArray:
    """The smallest clearance (m) of ``points`` (N, 3) from every body of ``track``, the same
    bodies the check uses, without the take-off waivers (no path, just positions), shape
    (N,)."""
    bodies = _track_bodies(track, None, config, None)
    out = np.empty(points.shape[0])
    for a in range(0, points.shape[0], STATIC_CHUNK):
        p = points[a:a + STATIC_CHUNK]
        t = np.zeros(p.shape[0])
        c = np.full(p.shape[0], np.inf)
        for body in bodies:
            j = np.arange(body.n)
            c = np.minimum(c, body.clearance(p[:, None, :], t[:, None], j[None, :]).min(axis=1))
        out[a:a + STATIC_CHUNK] = c
    return out


# ---------------------------------------------------------------------------------------------
# Linearised contacts (the repair's half-spaces).

_GRAD_STEP_M = 1e-4
_PUSH_STEP_M = 0.05  # the search for how far a sample must move, in these steps ...
_PUSH_MAX_M = 6.0  # ... up to this far
_PUSH_DIRECTIONS = 8  # candidate directions across the path where the gradient runs along it


def _distance_along(clearance: Clearance, pts: FloatArray, t: FloatArray, j: np.ndarray,
                    dirs: FloatArray, target_m: float) -> FloatArray:
    """How far each sample ``pts`` (R, 3) must move along each of its directions ``dirs``
    (R, D, 3) until the clearance reaches ``target_m``, searched in ``_PUSH_STEP_M`` steps up
    to ``_PUSH_MAX_M``: shape (R, D), inf where it does not within that."""
    r, nd = dirs.shape[:2]
    steps = _PUSH_STEP_M * np.arange(0, int(_PUSH_MAX_M / _PUSH_STEP_M) + 1)
    probe = pts[:, None, None] + steps[None, None, :, None] * dirs[:, :, None]
    k = nd * steps.size
    c = clearance(probe.reshape(r, k, 3), np.repeat(t[:, None], k, axis=1),
                  np.repeat(j[:, None], k, axis=1)).reshape(r, nd, steps.size)
    clear = c >= target_m
    first = np.argmax(clear, axis=2)
    out: FloatArray = np.where(clear.any(axis=2), steps[first], np.inf)
    return out


def _push_direction(clearance: Clearance, velocity: FloatArray, p: FloatArray, t: float,
                    j: int, target_m: float) -> FloatArray:
    """One unit direction (3,) to move a contact's deepest sample ``p`` off its body: across
    the path (perpendicular to ``velocity``), the one of ``_PUSH_DIRECTIONS`` (and the
    gradient's part across the path) that clears soonest; the clearance's gradient itself
    where none across the path clears (a steep dive into the ground).

    Moving a sample along the path only re-times it, and the samples of one contact pushed
    by their own nearest faces point opposite ways where the path crosses a body (in front
    of a bar, then behind it): no smooth path keeps both. One direction across the path for
    the whole contact goes round the body."""
    grad = np.empty(3)
    for a in range(3):
        step = np.zeros(3)
        step[a] = _GRAD_STEP_M
        pair = np.stack([p + step, p - step])
        c = clearance(pair, np.full(2, t), np.full(2, j))
        grad[a] = (c[0] - c[1]) / (2 * _GRAD_STEP_M)
    g = grad / max(float(np.linalg.norm(grad)), 1e-12)
    speed = float(np.linalg.norm(velocity))
    if speed < 1e-6:
        return g
    v = velocity / speed
    helper = np.array([0.0, 0.0, 1.0]) if abs(v[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = helper - (helper @ v) * v
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(v, e1)
    ang = 2 * np.pi * np.arange(_PUSH_DIRECTIONS) / _PUSH_DIRECTIONS
    cand = np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2
    across = g - (g @ v) * v
    if np.linalg.norm(across) > 1e-6:
        cand = np.vstack([across / np.linalg.norm(across), cand])
    dist = _distance_along(clearance, p[None], np.array([t]), np.array([j]), cand[None],
                           target_m)[0]
    if not np.isfinite(dist).any():
        return g
    out: FloatArray = cand[int(np.argmin(dist))]
    return out


def contact_half_spaces(track: Track, traj: Trajectory, config: ClearanceConfig,
                        violations: list[Violation], times_s: list[FloatArray],
                        target_m: float
                        ) -> tuple[np.ndarray, FloatArray, FloatArray, FloatArray]:
    """Half-spaces that keep the path ``target_m`` from the body of each violation: one row
    per sample time of ``times_s[i]`` (over violation ``i``) where the path is closer than
    that to violation ``i``'s body.

    Each row moves the sample ``p0`` off the body: the path at the same normalised time must
    satisfy ``n . p >= n . p0 + s``, with one direction ``n`` for all of a contact's samples
    (:func:`_push_direction`: across the path at its deepest sample) and ``s`` how far along
    ``n`` that sample's clearance reaches ``target_m`` (a search, not a linearisation).
    Only the violated bodies get rows (a row for a body the path merely passes near, say the
    ground under a take-off, would demand the buffer where the track itself does not allow
    it).

    Returns (segment (R,), tau (R,) in [0, 1] over the whole segment (all its pieces), normal
    (R, 3), offset (R,)) in world metres.
    """
    empty = np.zeros(0, dtype=int), np.zeros(0), np.zeros((0, 3)), np.zeros(0)
    if not violations:
        return empty
    bounds = speed_bounds(traj, PIECES)
    bodies = _track_bodies(track, traj, config, bounds.max(axis=1))
    # Segments (not pieces): the rows are kept on segments, in tau over the whole segment.
    starts, lengths = traj.segment_starts_s, traj.segment_durations_s
    n_seg = starts.size
    segs, taus, normals, offsets = [], [], [], []
    for v, times in zip(violations, times_s, strict=True):
        match = [(body, j) for body in bodies for j in range(body.n)
                 if body.kind is v.kind and body.gate[j] == v.gate
                 and body.obstacle[j] == v.obstacle]
        if not match:
            continue
        body, j = match[0]
        t = np.clip(np.asarray(times, dtype=float), 0.0, traj.duration_s)
        jj = np.full(t.size, j)
        pts = traj.evaluate(t)
        c0 = body.clearance(pts, t, jj)
        close = c0 < target_m
        if not close.any():
            continue
        pts, t, jj, c0 = pts[close], t[close], jj[close], c0[close]
        deep = int(np.argmin(c0))
        n = _push_direction(body.clearance, traj.evaluate(t[deep], 1), pts[deep],
                            float(t[deep]), j, target_m)
        shift = _distance_along(body.clearance, pts, t, jj,
                                np.broadcast_to(n, (t.size, 1, 3)), target_m)[:, 0]
        ok = np.isfinite(shift)
        if not ok.any():
            continue
        seg = np.clip(np.searchsorted(starts, t[ok], side="right") - 1, 0, n_seg - 1)
        segs.append(seg)
        taus.append(np.clip((t[ok] - starts[seg]) / lengths[seg], 0.0, 1.0))
        normals.append(np.broadcast_to(n, (int(ok.sum()), 3)))
        offsets.append(pts[ok] @ n + shift[ok])
    if not segs:
        return empty
    return (np.concatenate(segs), np.concatenate(taus), np.concatenate(normals),
            np.concatenate(offsets))


PASSAGE_CHECK_DT_S = 0.002  # passage depths are read at this step


def passage_depths_m(track: Track, traj: Trajectory,
                     dt_s: float = PASSAGE_CHECK_DT_S) -> FloatArray:
    """How far the path goes through each rectangle gate's plane around its passage, m, shape
    (P,) in flight order: the smaller of how deep it came from behind the plane (since the
    previous passage, until it last crossed to the front) and how far it went beyond it
    (until the next passage, or until it turned back behind the plane). A path that only
    touches the plane and turns back has a depth near zero: the referee, which counts the
    centre's crossing, sees the smallest tracking error as a miss. ``inf`` for a sphere
    waypoint (no plane)."""
    times = np.asarray(traj.gate_times_s, dtype=float)
    out = np.full(times.size, np.inf)
    for k, (gi, tg) in enumerate(zip(track.passages, times, strict=True)):
        gate = track.gates[gi]
        if gate.shape == "sphere":
            continue
        t_prev = times[k - 1] if k > 0 else 0.0
        t_next = times[k + 1] if k + 1 < times.size else traj.duration_s
        rot = np.asarray(gate.rotation, dtype=float)
        centre = np.asarray(gate.position, dtype=float)
        depths = []
        for lo, hi, sign in ((tg, t_next, 1.0), (t_prev, tg, -1.0)):
            n = max(2, math.ceil((hi - lo) / dt_s) + 1)
            t = np.linspace(lo, hi, n) if sign > 0 else np.linspace(hi, lo, n)
            x = sign * gate_local(traj.evaluate(t), centre, rot)[:, 0]
            back = np.flatnonzero(x[1:] < -1e-9)  # where it returned through the plane
            run = x[1:back[0] + 1] if back.size else x[1:]
            depths.append(float(run.max()) if run.size else 0.0)
        out[k] = max(0.0, min(depths))
    return out
