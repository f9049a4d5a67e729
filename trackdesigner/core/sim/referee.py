"""The race referee: gate passages, crashes and lap times along a simulated path.

Frames and units: world z-up, metres, seconds. A gate's local frame (``gate.rotation``, gate ->
world) has x along the direction of flight, y across the width, z across the height; a point
``p`` has gate coordinates ``R.T @ (p - centre)``.

Rules (one :class:`Referee` per run, fed the path piecewise):

* A passage counts when a path segment crosses the plane of the *next* gate in course order
  from x < 0 to x >= 0 with the interpolated crossing point inside the opening
  (|y| <= width/2, |z| <= height/2). Its time is interpolated linearly in the segment.
* A gate-frame crash is the drone sphere touching any gate's frame, modelled as the slab
  |x| <= depth/2 + r whose cross-section is the outer rectangle (half size + border + r) minus
  the opening shrunk by r (a box-expanded approximation of the sphere-frame contact). It is
  tested at every sample and where each segment crosses x = -(depth/2 + r), 0 and
  depth/2 + r, so a fast drone cannot tunnel through the frame between samples.
* A ground crash is z <= ground + ``ground_epsilon_m`` once the drone has been above
  ground + ``takeoff_height_m`` (or z < ground - ``ground_epsilon_m`` at any time).
* Out of bounds is leaving the track's box (gates, start pose and the first sample) widened by
  ``bounds_margin_m`` horizontally and upwards; non-finite positions are out of bounds.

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
from trackdesigner.core.track.model import Track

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
    """Referee geometry, metres: gate frame size, vehicle radius, arena bounds, ground rules."""

    frame_border_m: float = 0.1
    frame_depth_m: float = 0.05
    drone_radius_m: float = 0.15
    bounds_margin_m: float = 10.0
    ground_z_m: float = 0.0
    ground_epsilon_m: float = 0.02
    takeoff_height_m: float = 0.1

    def __post_init__(self) -> None:
        for name in ("frame_border_m", "frame_depth_m", "drone_radius_m", "bounds_margin_m",
                     "ground_z_m", "ground_epsilon_m", "takeoff_height_m"):
            value = getattr(self, name)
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


_CODES = {1: CrashReason.GATE_FRAME, 2: CrashReason.GROUND, 3: CrashReason.OUT_OF_BOUNDS}

# Columns of the packed per-gate array: centre (0:3), rotation gate->world row-major (3:12),
# outer half width/height, opening half width/height shrunk by r, opening half width/height.
_OW, _OH, _IW, _IH, _HW, _HH = 12, 13, 14, 15, 16, 17
# params: slab half-thickness, ground z, ground epsilon, take-off height, lower (4:7), upper (7:10)
# istate: next passage, crash code, airborne flag, started flag; fstate: crash time.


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
                 first: bool) -> float:
    """Earliest time the sphere touches any frame along the path (inf if never)."""
    t_hit = np.inf
    m = pos.shape[0]
    for g in range(gates.shape[0]):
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
    return t_hit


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
             params: FloatArray, istate: np.ndarray, fstate: FloatArray,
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
    t_crash, code = _frame_crash(pos, times, gates, params[0], first), 1
    t_env, code_env = _environment_crash(pos, times, params, istate, first)
    if t_env < t_crash:
        t_crash, code = t_env, code_env
    _passages(pos, times, gates, passages, istate, ptimes, t_crash)
    if code != 0 and t_crash < np.inf and istate[0] < passages.shape[0]:
        istate[1] = code
        fstate[0] = t_crash
    return True


def _pack_gates(track: Track, config: RaceConfig) -> FloatArray:
    """Per-gate geometry in the kernels' column layout, shape (n_gates, 18)."""
    r, border = config.drone_radius_m, config.frame_border_m
    half = track.gate_sizes / 2.0
    return np.ascontiguousarray(np.hstack([
        track.gate_centres, track.gate_rotations.reshape(-1, 9),
        half + border + r, half - r, half]), dtype=np.float64)


class Referee:
    """Race logic of one run: feed it the path with :meth:`update`, read the result."""

    def __init__(self, track: Track, config: RaceConfig | None = None) -> None:
        self._track = track
        self._config = config if config is not None else RaceConfig()
        c = self._config
        self._gates = _pack_gates(track, c)
        self._passage_gates = np.ascontiguousarray(track.passage_array, dtype=np.int64)
        lo, hi = track.bounds(c.bounds_margin_m)
        self._params = np.concatenate([
            [c.frame_depth_m / 2.0 + c.drone_radius_m, c.ground_z_m, c.ground_epsilon_m,
             c.takeoff_height_m], lo, hi]).astype(np.float64)
        self._istate = np.zeros(4, dtype=np.int64)
        self._fstate = np.full(1, np.nan)
        self._ptimes = np.full(self._passage_gates.size, np.nan)
        self._margin_m = c.bounds_margin_m

    def update(self, positions: FloatArray, times: FloatArray) -> None:
        """Advance along the path piece ``positions`` (n+1, 3) world m at ``times`` (n+1,) s.

        The first row repeats the last sample of the previous call (on the first call it is
        the start, checked too). Times must be finite and non-decreasing.
        """
        if self._istate[1] != 0 or self._istate[0] >= self._ptimes.size:
            return
        pos = np.ascontiguousarray(positions, dtype=np.float64)
        t = np.ascontiguousarray(times, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3 or t.shape != (pos.shape[0],) or t.size == 0:
            raise ValueError(f"need positions (n+1, 3) and times (n+1,), got {pos.shape} and "
                             f"{t.shape}")
        if self._istate[3] == 0 and np.all(np.isfinite(pos[0])):
            # the start counts as inside the arena, like the track's start pose
            self._params[4:7] = np.minimum(self._params[4:7], pos[0] - self._margin_m)
            self._params[7:10] = np.maximum(self._params[7:10], pos[0] + self._margin_m)
        if not _advance(pos, t, self._gates, self._passage_gates, self._params, self._istate,
                        self._fstate, self._ptimes):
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
    def crashed(self) -> bool:
        return bool(self._istate[1] != 0)

    @property
    def crash_reason(self) -> CrashReason | None:
        return _CODES.get(int(self._istate[1]))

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
