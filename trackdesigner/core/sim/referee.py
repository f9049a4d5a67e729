"""The race referee: gate passages, crashes and lap times along a simulated path.

Frames and units: world z-up, metres, seconds. A gate's local frame (``gate.rotation``, gate ->
world) has x along the direction of flight, y across the width, z across the height; a point
``p`` has gate coordinates ``R.T @ (p - centre)``.

Rules (one :class:`Referee` per run, fed the path piecewise):

* A passage of a rectangular gate counts when a path segment crosses the plane of the *next*
  gate in course order from x < 0 to x >= 0 with the interpolated crossing point inside the
  opening (|y| <= width/2, |z| <= height/2). Its time is interpolated linearly in the segment.
* A passage of a sphere gate (a waypoint) counts when a path segment comes within the gate's
  radius of its centre (its closest approach to the centre, in any direction, is within the
  radius); its time is interpolated where the segment enters the sphere (no earlier along the
  segment than a passage already made on it), so it does not depend on the sampling.
* A gate-frame crash is the drone sphere touching any rectangular gate's frame, modelled as the
  slab |x| <= depth/2 + r whose cross-section is the outer rectangle (half size + border + r)
  minus the opening shrunk by r (a box-expanded approximation of the sphere-frame contact). It
  is tested at every sample and where each segment crosses x = -(depth/2 + r), 0 and
  depth/2 + r, so a fast drone cannot tunnel through the frame between samples. The border is
  each gate's own (``Gate.border_m``) unless ``RaceConfig.frame_border_m`` overrides it.
  Sphere gates have no frame.
* An obstacle crash is the drone sphere touching an obstacle (a pole: the vertical cylinder
  from z = 0 to its top; a box), exactly: the distance from the path to the (convex) obstacle is
  convex along each segment, so the first point within r is found by a search along the
  segment, not only at the samples (no tunnelling).
* A ground crash is z <= ground + ``ground_epsilon_m`` once the drone has been above
  ground + ``takeoff_height_m`` (or z < ground - ``ground_epsilon_m`` at any time).
* Out of bounds, for a track with an arena: the drone sphere leaving the arena through its
  sides or its top (the floor is the ground rule above); without an arena, leaving the
  track's box (gates, start pose and the first sample) widened by ``bounds_margin_m``
  horizontally and upwards. Non-finite positions are out of bounds.

The earliest event wins: passages before a crash count, none after. The result is final once
the drone has crashed or made the last passage; later updates do nothing.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Any, TypeVar

import numpy as np

from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.track.model import TRACK_BOUNDS_MARGIN_M, Pole, Track

_F = TypeVar("_F", bound=Callable[..., Any])

try:
    from numba import njit
except ImportError:  # pragma: no cover - without numba the kernels run as (slow) Python

    def njit(*_args: Any, **_kwargs: Any) -> Callable[[_F], _F]:  # type: ignore[no-redef]  # fallback
        def wrap(func: _F) -> _F:
            return func

        return wrap


MAX_LENGTH_M = 1.0e3


@dataclass(frozen=True)
class RaceConfig:
    """Referee geometry, metres: gate frame size, vehicle radius, arena bounds, ground rules.

    ``frame_border_m``: None uses each gate's own ``border_m``; a number overrides every gate's.
    """

    frame_border_m: float | None = None
    frame_depth_m: float = 0.05
    drone_radius_m: float = 0.15
    bounds_margin_m: float = TRACK_BOUNDS_MARGIN_M
    ground_z_m: float = 0.0
    ground_epsilon_m: float = 0.02
    takeoff_height_m: float = 0.1

    def __post_init__(self) -> None:
        for name in ("frame_border_m", "frame_depth_m", "drone_radius_m", "bounds_margin_m",
                     "ground_z_m", "ground_epsilon_m", "takeoff_height_m"):
            value = getattr(self, name)
            if value is None and name == "frame_border_m":
                continue
            if isinstance(value, bool) or not isinstance(value, int | float | np.number):
                raise InvalidOptionError(f"{name} must be a number, got {type(value).__name__}")
            v = float(value)
            if not math.isfinite(v) or abs(v) > MAX_LENGTH_M:
                raise InvalidOptionError(f"{name} must be finite and within +-{MAX_LENGTH_M:g} m"
                                         f", got {v}")
            if name != "ground_z_m" and v < 0.0:
                raise InvalidOptionError(f"{name} must be >= 0, got {v:g}")
            object.__setattr__(self, name, v)
        if self.takeoff_height_m < self.ground_epsilon_m:
            raise InvalidOptionError("takeoff_height_m must be >= ground_epsilon_m")


class CrashReason(Enum):
    """Why a run ended in a crash."""

    GATE_FRAME = "gate_frame"
    GROUND = "ground"
    OUT_OF_BOUNDS = "out_of_bounds"
    OBSTACLE = "obstacle"


_CODES = {1: CrashReason.GATE_FRAME, 2: CrashReason.GROUND, 3: CrashReason.OUT_OF_BOUNDS,
          4: CrashReason.OBSTACLE}

# Columns of the packed per-gate array: centre (0:3), rotation gate->world row-major (3:12),
# outer half width/height (-1 for a sphere gate: no frame), opening half width/height shrunk
# by r, opening half width/height, sphere radius (-1 for a rectangular gate).
_OW, _OH, _IW, _IH, _HW, _HH, _SR = 12, 13, 14, 15, 16, 17, 18
# Columns of the packed per-obstacle array: kind (0 pole, 1 box), x, y, z (a pole's top, a
# box's centre), a pole's radius or a box's half sizes (4:7), a box's cos/sin yaw (7:9).
_N_OBSTACLE_COLS = 9
# params: slab half-thickness, ground z, ground epsilon, take-off height, lower (4:7), upper
# (7:10), drone radius (10)
# istate: next passage, crash code, airborne flag, started flag, crash index (gate or
# obstacle, -1 if none); fstate: crash time.
_SEARCH_STEPS = 60  # golden-section / bisection steps along a segment near an obstacle
_GOLDEN = 0.6180339887498949


@njit(cache=True, nogil=True)
def _local(gates: FloatArray, g: int, p: FloatArray) -> tuple[float, float, float]:
    """Gate ``g`` coordinates (x, y, z) of world point ``p``."""
    dx, dy, dz = p[0] - gates[g, 0], p[1] - gates[g, 1], p[2] - gates[g, 2]
    return (gates[g, 3] * dx + gates[g, 6] * dy + gates[g, 9] * dz,
            gates[g, 4] * dx + gates[g, 7] * dy + gates[g, 10] * dz,
            gates[g, 5] * dx + gates[g, 8] * dy + gates[g, 11] * dz)


@njit(cache=True, nogil=True)
def _on_frame(gates: FloatArray, g: int, y: float, z: float) -> bool:
    """In-plane point (gate y, z) within the expanded frame ring (NaN -> False)."""
    ay, az = abs(y), abs(z)
    if not (ay <= gates[g, _OW] and az <= gates[g, _OH]):
        return False
    return not (ay <= gates[g, _IW] and az <= gates[g, _IH])


@njit(cache=True, nogil=True)
def _frame_crash(pos: FloatArray, times: FloatArray, gates: FloatArray, slab: float,
                 first: bool) -> tuple[float, int]:
    """Earliest (time, gate) the sphere touches any frame along the path ((inf, -1) if never)."""
    t_hit, g_hit = np.inf, -1
    m = pos.shape[0]
    for g in range(gates.shape[0]):
        if gates[g, _SR] >= 0.0:  # a sphere gate has no frame
            continue
        t_gate = t_hit
        ax, ay, az = _local(gates, g, pos[0])
        if first and abs(ax) <= slab and _on_frame(gates, g, ay, az):
            t_hit = min(t_hit, times[0])
        for k in range(1, m):
            if times[k - 1] >= t_hit:
                break
            bx, by, bz = _local(gates, g, pos[k])
            for plane in (-slab, 0.0, slab):
                da, db = ax - plane, bx - plane
                if (da < 0.0 < db) or (db < 0.0 < da):
                    f = da / (da - db)
                    if _on_frame(gates, g, ay + f * (by - ay), az + f * (bz - az)):
                        t_hit = min(t_hit, times[k - 1] + f * (times[k] - times[k - 1]))
            if abs(bx) <= slab and _on_frame(gates, g, by, bz):
                t_hit = min(t_hit, times[k])
            ax, ay, az = bx, by, bz
        if t_hit < t_gate:
            g_hit = g
    return t_hit, g_hit


@njit(cache=True, nogil=True)
def _obstacle_distance(obs: FloatArray, j: int, p: FloatArray, a: FloatArray,
                       f: float) -> float:
    """Distance from the point ``p + f (a - p)`` to obstacle ``j`` (0 inside it)."""
    px, py, pz = p[0] + f * (a[0] - p[0]), p[1] + f * (a[1] - p[1]), p[2] + f * (a[2] - p[2])
    dx, dy = px - obs[j, 1], py - obs[j, 2]
    if obs[j, 0] == 0.0:  # a pole: radius obs[j, 4], from z = 0 to its top obs[j, 3]
        dr = max(math.sqrt(dx * dx + dy * dy) - obs[j, 4], 0.0)
        dz = max(max(pz - obs[j, 3], -pz), 0.0)
        return math.sqrt(dr * dr + dz * dz)
    c, s = obs[j, 7], obs[j, 8]
    qx = max(abs(c * dx + s * dy) - obs[j, 4], 0.0)
    qy = max(abs(c * dy - s * dx) - obs[j, 5], 0.0)
    qz = max(abs(pz - obs[j, 3]) - obs[j, 6], 0.0)
    return math.sqrt(qx * qx + qy * qy + qz * qz)


@njit(cache=True, nogil=True)
def _first_touch(obs: FloatArray, j: int, a: FloatArray, b: FloatArray, da: float,
                 db: float, r: float) -> float:
    """First fraction f in [0, 1] of the segment a -> b within ``r`` of obstacle ``j`` (-1 if
    none). The distance is convex in f: a golden-section search for a point within r, then a
    bisection for the first one."""
    if da <= r:
        return 0.0
    length = math.sqrt((b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2 + (b[2] - a[2]) ** 2)
    if not 0.5 * (da + db - length) <= r:  # the distance is 1-Lipschitz along the segment
        return -1.0
    hit = -1.0
    if db <= r:
        hit = 1.0
    else:
        lo, hi = 0.0, 1.0
        x1, x2 = hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo)
        f1, f2 = _obstacle_distance(obs, j, a, b, x1), _obstacle_distance(obs, j, a, b, x2)
        for _ in range(_SEARCH_STEPS):
            if f1 <= r:
                hit = x1
                break
            if f2 <= r:
                hit = x2
                break
            if f1 < f2:
                hi, x2, f2 = x2, x1, f1
                x1 = hi - _GOLDEN * (hi - lo)
                f1 = _obstacle_distance(obs, j, a, b, x1)
            else:
                lo, x1, f1 = x1, x2, f2
                x2 = lo + _GOLDEN * (hi - lo)
                f2 = _obstacle_distance(obs, j, a, b, x2)
        if hit < 0.0:
            return -1.0
    lo, hi = 0.0, hit  # distance(lo) > r >= distance(hi)
    for _ in range(_SEARCH_STEPS):
        mid = 0.5 * (lo + hi)
        if _obstacle_distance(obs, j, a, b, mid) <= r:
            hi = mid
        else:
            lo = mid
    return hi


@njit(cache=True, nogil=True)
def _obstacle_crash(pos: FloatArray, times: FloatArray, obs: FloatArray,
                    r: float) -> tuple[float, int]:
    """Earliest (time, obstacle) the sphere touches an obstacle ((inf, -1) if never)."""
    t_hit, j_hit = np.inf, -1
    m = pos.shape[0]
    for j in range(obs.shape[0]):
        da = _obstacle_distance(obs, j, pos[0], pos[0], 0.0)
        if da <= r:
            if times[0] < t_hit:
                t_hit, j_hit = times[0], j
            continue
        for k in range(1, m):
            if times[k - 1] >= t_hit:
                break
            db = _obstacle_distance(obs, j, pos[k], pos[k], 0.0)
            f = _first_touch(obs, j, pos[k - 1], pos[k], da, db, r)
            if f >= 0.0:
                t = times[k - 1] + f * (times[k] - times[k - 1])
                if t < t_hit:
                    t_hit, j_hit = t, j
                break
            da = db
    return t_hit, j_hit


@njit(cache=True, nogil=True)
def _environment_crash(pos: FloatArray, times: FloatArray, params: FloatArray,
                       istate: np.ndarray, first: bool) -> tuple[float, int]:
    """Earliest (time, code) of a ground (2) or out-of-bounds (3) crash; updates airborne."""
    ground, eps, takeoff = params[1], params[2], params[3]
    lo, hi = params[4:7], params[7:10]
    airborne = istate[2] != 0
    for k in range(0 if first else 1, pos.shape[0]):
        p = pos[k]
        if not (lo[0] <= p[0] <= hi[0] and lo[1] <= p[1] <= hi[1] and p[2] <= hi[2]):
            f = 1.0
            if k > 0:  # where the segment leaves the box (the previous sample was inside)
                a = pos[k - 1]
                for i in range(3):
                    if p[i] > hi[i]:
                        f = min(f, (hi[i] - a[i]) / (p[i] - a[i]))
                    elif i < 2 and p[i] < lo[i]:
                        f = min(f, (lo[i] - a[i]) / (p[i] - a[i]))
            istate[2] = airborne
            t0 = times[k - 1] if k > 0 else times[k]
            return t0 + f * (times[k] - t0), 3
        if p[2] > ground + takeoff:
            airborne = True
        if (airborne and p[2] <= ground + eps) or p[2] < ground - eps:
            f, t0 = 1.0, times[k]
            if k > 0:
                t0 = times[k - 1]
                za, level = pos[k - 1, 2], ground + eps if airborne else ground - eps
                if za > level:
                    f = (za - level) / (za - p[2])
            istate[2] = airborne
            return t0 + f * (times[k] - t0), 2
    istate[2] = airborne
    return np.inf, 0


@njit(cache=True, nogil=True)
def _sphere_entry(gates: FloatArray, g: int, a: FloatArray, b: FloatArray,
                  f_min: float) -> float:
    """First fraction in [f_min, 1] of the segment a -> b within sphere gate ``g``'s radius of
    its centre (-1 if the segment's closest approach there stays outside)."""
    wx, wy, wz = a[0] - gates[g, 0], a[1] - gates[g, 1], a[2] - gates[g, 2]
    dx, dy, dz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    dd, wd = dx * dx + dy * dy + dz * dz, wx * dx + wy * dy + wz * dz
    c = wx * wx + wy * wy + wz * wz - gates[g, _SR] ** 2  # |w + f d|^2 - R^2 at f = 0
    if dd * f_min * f_min + 2.0 * wd * f_min + c <= 0.0:  # inside at f_min already
        return f_min
    if not dd > 0.0:
        return -1.0
    f_close = min(max(-wd / dd, f_min), 1.0)
    if not dd * f_close * f_close + 2.0 * wd * f_close + c <= 0.0:
        return -1.0
    disc = max(wd * wd - dd * c, 0.0)
    return min(max((-wd - math.sqrt(disc)) / dd, f_min), f_close)


@njit(cache=True, nogil=True)
def _passages(pos: FloatArray, times: FloatArray, gates: FloatArray, passages: np.ndarray,
              istate: np.ndarray, ptimes: FloatArray, t_stop: float) -> None:
    """Record the in-order passages before ``t_stop``; advances ``istate[0]``."""
    nxt, n_pass = istate[0], passages.shape[0]
    for k in range(1, pos.shape[0]):
        if nxt >= n_pass or times[k - 1] >= t_stop:
            break
        f_prev, last_g = 0.0, -1
        while nxt < n_pass:  # a long segment may pass several gates, in order along it
            g = passages[nxt]
            if g == last_g:
                break
            if gates[g, _SR] >= 0.0:  # a sphere: where the segment comes within the radius
                f = _sphere_entry(gates, g, pos[k - 1], pos[k], f_prev)
                if f < 0.0:
                    break
                tc = times[k - 1] + f * (times[k] - times[k - 1])
                if tc >= t_stop:
                    break
                ptimes[nxt] = tc
                nxt += 1
                f_prev, last_g = f, g
                continue
            ax, ay, az = _local(gates, g, pos[k - 1])
            bx, by, bz = _local(gates, g, pos[k])
            if not (ax < 0.0 <= bx):
                break
            f = ax / (ax - bx)
            if f < f_prev:
                break
            if not (abs(ay + f * (by - ay)) <= gates[g, _HW]
                    and abs(az + f * (bz - az)) <= gates[g, _HH]):
                break
            tc = times[k - 1] + f * (times[k] - times[k - 1])
            if tc >= t_stop:
                break
            ptimes[nxt] = tc
            nxt += 1
            f_prev, last_g = f, g
    istate[0] = nxt


@njit(cache=True, nogil=True)
def _advance(pos: FloatArray, times: FloatArray, gates: FloatArray, passages: np.ndarray,
             obstacles: FloatArray, params: FloatArray, istate: np.ndarray, fstate: FloatArray,
             ptimes: FloatArray) -> bool:
    """One referee step over a path piece; False (state untouched) if ``times`` is invalid."""
    m = pos.shape[0]
    if not np.isfinite(times[0]) or not np.isfinite(times[m - 1]):
        return False
    for k in range(1, m):
        if not times[k] >= times[k - 1]:
            return False
    first = istate[3] == 0
    istate[3] = 1
    t_crash, index = _frame_crash(pos, times, gates, params[0], first)
    code = 1
    t_obs, j_obs = _obstacle_crash(pos, times, obstacles, params[10])
    if t_obs < t_crash:
        t_crash, code, index = t_obs, 4, j_obs
    t_env, code_env = _environment_crash(pos, times, params, istate, first)
    if t_env < t_crash:
        t_crash, code, index = t_env, code_env, -1
    _passages(pos, times, gates, passages, istate, ptimes, t_crash)
    if code != 0 and t_crash < np.inf and istate[0] < passages.shape[0]:
        istate[1] = code
        istate[4] = index
        fstate[0] = t_crash
    return True


advance_referee = _advance  # the simulator's compiled LQR path calls the kernel directly


def _pack_gates(track: Track, config: RaceConfig) -> FloatArray:
    """Per-gate geometry in the kernels' column layout, shape (n_gates, 19)."""
    r = config.drone_radius_m
    border = (track.gate_borders[:, None] if config.frame_border_m is None
              else np.full((len(track.gates), 1), config.frame_border_m))
    half = track.gate_sizes / 2.0
    sphere = np.array([g.shape == "sphere" for g in track.gates])
    radius = np.array([g.radius_m if g.radius_m is not None and g.shape == "sphere" else -1.0
                       for g in track.gates], dtype=np.float64)
    outer = np.where(sphere[:, None], -1.0, half + border + r)
    return np.ascontiguousarray(np.hstack([
        track.gate_centres, track.gate_rotations.reshape(-1, 9),
        outer, half - r, half, radius[:, None]]), dtype=np.float64)


def _pack_obstacles(track: Track) -> FloatArray:
    """Per-obstacle geometry in the kernels' column layout, shape (n_obstacles, 9)."""
    rows = np.zeros((len(track.obstacles), _N_OBSTACLE_COLS), dtype=np.float64)
    for j, o in enumerate(track.obstacles):
        if isinstance(o, Pole):
            rows[j, :5] = (0.0, *o.position, o.radius_m)
        else:
            rows[j] = (1.0, *o.center, *(s / 2.0 for s in o.size), math.cos(o.yaw_rad),
                       math.sin(o.yaw_rad))
    return rows


class Referee:
    """Race logic of one run: feed it the path with :meth:`update`, read the result."""

    def __init__(self, track: Track, config: RaceConfig | None = None) -> None:
        self._track = track
        self._config = config if config is not None else RaceConfig()
        c = self._config
        self._gates = _pack_gates(track, c)
        self._obstacles = _pack_obstacles(track)
        self._passage_gates = np.ascontiguousarray(track.passage_array, dtype=np.int64)
        self._arena = track.arena is not None
        if track.arena is not None:  # the drone sphere stays inside: the centre within r less
            r = c.drone_radius_m
            lo = np.array(track.arena.lower) + r
            hi = np.array(track.arena.upper) - r
        else:
            lo, hi = track.bounds(c.bounds_margin_m)
        self._params = np.concatenate([
            [c.frame_depth_m / 2.0 + c.drone_radius_m, c.ground_z_m, c.ground_epsilon_m,
             c.takeoff_height_m], lo, hi, [c.drone_radius_m]]).astype(np.float64)
        self._istate = np.zeros(5, dtype=np.int64)
        self._istate[4] = -1
        self._fstate = np.full(1, np.nan)
        self._ptimes = np.full(self._passage_gates.size, np.nan)
        self._margin_m = c.bounds_margin_m

    def update(self, positions: FloatArray, times: FloatArray, *, checked: bool = True
               ) -> None:
        """Advance along the path piece ``positions`` (n+1, 3) world m at ``times`` (n+1,) s.

        The first row repeats the last sample of the previous call (on the first call it is
        the start, checked too). Times must be finite and non-decreasing. ``checked=False``
        skips the shape checks (the simulator's own contiguous float64 arrays)."""
        if self._istate[1] != 0 or self._istate[0] >= self._ptimes.size:
            return
        if checked:
            pos = np.ascontiguousarray(positions, dtype=np.float64)
            t = np.ascontiguousarray(times, dtype=np.float64)
            if pos.ndim != 2 or pos.shape[1] != 3 or t.shape != (pos.shape[0],) \
                    or t.size == 0:
                raise ValueError(f"need positions (n+1, 3) and times (n+1,), got {pos.shape} "
                                 f"and {t.shape}")
        else:
            pos, t = positions, times
        if self._istate[3] == 0 and not self._arena and np.all(np.isfinite(pos[0])):
            # the start counts as inside the arena, like the track's start pose
            self._params[4:7] = np.minimum(self._params[4:7], pos[0] - self._margin_m)
            self._params[7:10] = np.maximum(self._params[7:10], pos[0] + self._margin_m)
        if not _advance(pos, t, self._gates, self._passage_gates, self._obstacles, self._params,
                        self._istate, self._fstate, self._ptimes):
            raise ValueError("times must be finite and non-decreasing")

    @property
    def track(self) -> Track:
        return self._track

    def carry_over(self, other: Referee) -> None:
        """Continue ``other``'s race (passages, crash, the bounds seen) on this referee's
        track, if it has the same passages (an edited course of the same length); else keep
        this race as it is."""
        if other._ptimes.shape != self._ptimes.shape:
            return
        self._istate[:] = other._istate
        self._fstate[:] = other._fstate
        self._ptimes[:] = other._ptimes
        if not self._arena and not other._arena:  # an arena is fixed; the box grows
            self._params[4:7] = np.minimum(self._params[4:7], other._params[4:7])
            self._params[7:10] = np.maximum(self._params[7:10], other._params[7:10])

    @property
    def config(self) -> RaceConfig:
        return self._config

    @property
    def gates_passed(self) -> int:
        """Passages made so far (also the index of the next passage)."""
        return int(self._istate[0])

    @property
    def gates_total(self) -> int:
        """Passages in the race: ``len(track.passages)``."""
        return int(self._ptimes.size)

    @property
    def next_gate(self) -> int:
        """Index into ``track.passages`` of the next passage (= gates_total when finished)."""
        return int(self._istate[0])

    @property
    def passage_times_s(self) -> tuple[float, ...]:
        """Interpolated crossing time of each passage made, seconds."""
        return tuple(float(x) for x in self._ptimes[: self.gates_passed])

    @property
    def finished(self) -> bool:
        return self.gates_passed == self.gates_total

    @property
    def racing(self) -> bool:
        """Neither finished nor crashed (one cheap check: the simulator asks every period)."""
        st = self._istate
        return bool(st[1] == 0 and st[0] < self._ptimes.size)

    @property
    def crashed(self) -> bool:
        return bool(self._istate[1] != 0)

    @property
    def crash_reason(self) -> CrashReason | None:
        return _CODES.get(int(self._istate[1]))

    @property
    def crash_index(self) -> int | None:
        """Index into ``track.gates`` (a frame crash) or ``track.obstacles`` (an obstacle
        crash) of what the drone hit; None otherwise."""
        code, index = int(self._istate[1]), int(self._istate[4])
        return index if code in (1, 4) and index >= 0 else None

    @property
    def crash_detail(self) -> str | None:
        """What the drone hit, a short phrase: "the frame of G4" (the gate's name, else
        "gate 3", its place in the course, 1-based), "pole 2 (obstacles[1])" / "box 1
        (obstacles[0])" (1-based, with the index in ``track.obstacles``), "the ground", "the
        arena's bounds" / "the track's bounds"; None without a crash."""
        reason, index = self.crash_reason, self.crash_index
        if reason is None:
            return None
        if reason is CrashReason.GATE_FRAME and index is not None:
            gate = self._track.gates[index]
            return f"the frame of {gate.name if gate.name is not None else f'gate {index + 1}'}"
        if reason is CrashReason.OBSTACLE and index is not None:
            kind = "pole" if isinstance(self._track.obstacles[index], Pole) else "box"
            return f"{kind} {index + 1} (obstacles[{index}])"
        if reason is CrashReason.GROUND:
            return "the ground"
        return "the arena's bounds" if self._arena else "the track's bounds"

    @property
    def crash_time_s(self) -> float | None:
        """Interpolated time of the crash, seconds (None without a crash)."""
        return float(self._fstate[0]) if self.crashed else None

    @property
    def lap_times_s(self) -> tuple[float, ...]:
        """Completed laps' durations, seconds.

        A lap ends at the passage of the last gate of the sequence; lap 1 runs from t = 0,
        later laps from the previous lap's end. An open track has one lap, complete only when
        finished.
        """
        n_gates = len(self._track.gates)
        ends = self._ptimes[n_gates - 1: self.gates_passed: n_gates]
        return tuple(float(x) for x in np.diff(ends, prepend=0.0))
