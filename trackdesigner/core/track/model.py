"""The race track: ordered gates (each a pose and a rectangular opening with a frame, or a
waypoint sphere), obstacles (ground poles, boxes) and an optional arena (the flight volume).

Frames: world z-up, the ground at z = 0. A gate's local +x axis is the direction of flight
through it, local y spans its width and local z its height. Orientation is stored as a unit
quaternion (wxyz). A sphere gate (``shape="sphere"``) is passed by coming within ``radius_m``
of its centre; it has no frame and no direction (its orientation and sizes are unused).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Literal, cast, overload

import numpy as np

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.geometry.frames import (
    euler_zyx_from_quat,
    quat_normalize,
    rotmat_from_quat,
)
from trackdesigner.core.geometry.types import FloatArray, Vec3

MAX_NAME_CHARS = 200
MAX_GATES = 1000
MAX_OBSTACLES = 1000
DEFAULT_BORDER_M = 0.1
GATE_SHAPES = ("rectangle", "sphere")
MAX_LAPS = 100
MAX_COORDINATE_M = 1.0e5  # 100 km from the origin: anything larger is a typo or an attack
MAX_GATE_SIZE_M = 100.0
MAX_ANGLE_DEG = 3600.0


def check_finite(path: str, value: object, limit: float) -> float:
    """``value`` as float, refused unless finite and ``|value| <= limit``."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise InvalidTrackError(path, f"must be a number, got {type(value).__name__}")
    try:
        v = float(value)
    except OverflowError:
        raise InvalidTrackError(path, f"magnitude exceeds the limit {limit:g}") from None
    if not math.isfinite(v):
        raise InvalidTrackError(path, f"must be finite, got {v}")
    if abs(v) > limit:
        raise InvalidTrackError(path, f"magnitude {v:g} exceeds the limit {limit:g}")
    return v


def check_vector(path: str, value: object, length: int, limit: float) -> tuple[float, ...]:
    """A list of ``length`` finite numbers within ``limit``."""
    if isinstance(value, str | bytes) or not hasattr(value, "__len__"):
        raise InvalidTrackError(path, f"must be a list of {length} numbers")
    items = list(cast("Iterable[object]", value))  # not iterable: TypeError, as before
    if len(items) != length:
        raise InvalidTrackError(path, f"must have {length} numbers, got {len(items)}")
    return tuple(check_finite(f"{path}[{i}]", x, limit) for i, x in enumerate(items))


@overload
def check_name(path: str, value: object, *, required: Literal[True]) -> str: ...
@overload
def check_name(path: str, value: object, *, required: bool) -> str | None: ...


def check_name(path: str, value: object, *, required: bool) -> str | None:
    """``value`` if a string of 1-``MAX_NAME_CHARS`` characters; None allowed unless
    ``required``."""
    if value is None and not required:
        return None
    if not isinstance(value, str):
        raise InvalidTrackError(path, "must be a string")
    if not 1 <= len(value) <= MAX_NAME_CHARS:
        raise InvalidTrackError(path, f"must have 1-{MAX_NAME_CHARS} characters, got {len(value)}")
    return value


@contextmanager
def error_prefix(prefix: str) -> Iterator[None]:
    """Re-raise InvalidTrackError with ``prefix`` prepended to its path."""
    try:
        yield
    except InvalidTrackError as exc:
        path = f"{prefix}.{exc.path}" if exc.path else prefix
        raise InvalidTrackError(path, exc.reason) from None


def check_positive(path: str, value: object, limit: float) -> float:
    """``value`` as float, refused unless finite and ``0 < value <= limit``."""
    v = check_finite(path, value, limit)
    if v <= 0:
        raise InvalidTrackError(path, f"must be positive, got {v:g}")
    return v


@dataclass(frozen=True)
class Gate:
    """A gate: centre ``position`` (m, world; not below the ground, z >= 0), orientation
    ``quaternion_wxyz``, opening size (m), ``border_m``: the frame's width around the opening
    (m). With ``shape="sphere"`` a waypoint passed within ``radius_m`` (m) of the centre, no
    frame, no direction."""

    position: tuple[float, float, float]
    quaternion_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    width_m: float = 1.5
    height_m: float = 1.5
    name: str | None = None
    border_m: float = DEFAULT_BORDER_M
    shape: Literal["rectangle", "sphere"] = "rectangle"
    radius_m: float | None = None
    _rotation: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", check_vector("position", self.position, 3,
                                                          MAX_COORDINATE_M))
        q = check_vector("quaternion", self.quaternion_wxyz, 4, 1e6)
        try:
            q_unit = quat_normalize(q)
        except ValueError:
            raise InvalidTrackError("quaternion", "must not be the zero quaternion") from None
        object.__setattr__(self, "quaternion_wxyz", tuple(float(x) for x in q_unit))
        for key, attr in (("width", "width_m"), ("height", "height_m")):
            v = check_finite(key, getattr(self, attr), MAX_GATE_SIZE_M)
            if v <= 0:
                raise InvalidTrackError(key, f"must be positive, got {v:g}")
            object.__setattr__(self, attr, v)
        object.__setattr__(self, "name", check_name("name", self.name, required=False))
        z = self.position[2]
        if z < 0.0:
            who = f"gate {self.name}" if self.name is not None else "the gate"
            raise InvalidTrackError("position[2]", f"the centre of {who} is below the ground: "
                                                   f"z must be >= 0 (the ground), got {z:g}")
        object.__setattr__(self, "border_m", check_positive("border", self.border_m,
                                                            MAX_GATE_SIZE_M))
        if self.shape not in GATE_SHAPES:
            raise InvalidTrackError("shape", f"must be one of {', '.join(GATE_SHAPES)}")
        if self.shape == "sphere":
            if self.radius_m is None:
                raise InvalidTrackError("radius", "a sphere gate needs a radius")
            object.__setattr__(self, "radius_m", check_positive("radius", self.radius_m,
                                                                MAX_GATE_SIZE_M))
        elif self.radius_m is not None:
            raise InvalidTrackError("radius", "only a sphere gate (shape: sphere) has a radius")
        rot = rotmat_from_quat(self.quaternion_wxyz)
        rot.setflags(write=False)
        object.__setattr__(self, "_rotation", rot)

    @property
    def center(self) -> FloatArray:
        """Gate centre, shape (3,), metres."""
        return np.array(self.position)

    @property
    def rotation(self) -> FloatArray:
        """3x3 rotation gate -> world; columns are the gate's x (flight), y (width), z (height)."""
        return self._rotation

    @property
    def axis(self) -> FloatArray:
        """Unit direction of flight through the gate (its local +x), shape (3,)."""
        return self.rotation[:, 0]

    @property
    def yaw_pitch_roll_deg(self) -> tuple[float, float, float]:
        yaw, pitch, roll = euler_zyx_from_quat(self.quaternion_wxyz)
        return math.degrees(yaw), math.degrees(pitch), math.degrees(roll)

    @property
    def is_sphere(self) -> bool:
        """A waypoint sphere (no frame, no direction) rather than a framed rectangle."""
        return self.shape == "sphere"


@dataclass(frozen=True)
class Pole:
    """A vertical cylinder from the ground (z = 0) up to ``position[2]`` (its top), axis at
    ``position[:2]``, radius ``radius_m``; metres, world."""

    position: Vec3
    radius_m: float

    def __post_init__(self) -> None:
        p = check_vector("position", self.position, 3, MAX_COORDINATE_M)
        if p[2] <= 0:
            raise InvalidTrackError("position[2]", f"the top of a pole must be above the "
                                                   f"ground (z > 0), got {p[2]:g}")
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "radius_m", check_positive("radius", self.radius_m,
                                                            MAX_GATE_SIZE_M))


@dataclass(frozen=True)
class Box:
    """A box: ``center`` (m, world), edge lengths ``size`` (m) along its own x, y, z, turned by
    ``yaw_rad`` about world z (its z stays vertical)."""

    center: Vec3
    size: Vec3
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", check_vector("position", self.center, 3,
                                                        MAX_COORDINATE_M))
        size = check_vector("size", self.size, 3, MAX_COORDINATE_M)
        for i, v in enumerate(size):
            if v <= 0:
                raise InvalidTrackError(f"size[{i}]", f"must be positive, got {v:g}")
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "yaw_rad", math.radians(
            check_finite("yaw_deg", math.degrees(self.yaw_rad), MAX_ANGLE_DEG)))


Obstacle = Pole | Box


@dataclass(frozen=True)
class Arena:
    """The flight volume, an axis-aligned box ``lower`` .. ``upper`` (m, world); the ground
    z = 0 holds inside it too."""

    lower: Vec3
    upper: Vec3

    def __post_init__(self) -> None:
        lo = check_vector("lower", self.lower, 3, MAX_COORDINATE_M)
        hi = check_vector("upper", self.upper, 3, MAX_COORDINATE_M)
        for i in range(3):
            if not lo[i] < hi[i]:
                raise InvalidTrackError(f"upper[{i}]", f"must exceed lower[{i}] = {lo[i]:g}, "
                                                       f"got {hi[i]:g}")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)


@dataclass(frozen=True)
class StartPose:
    """Take-off pose, at rest: ``position`` (m, world) and heading ``yaw_rad``."""

    position: tuple[float, float, float]
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        p = check_vector("position", self.position, 3, MAX_COORDINATE_M)
        if p[2] < 0.0:
            raise InvalidTrackError("position[2]", f"the start is below the ground: z must be "
                                    f">= 0 (the ground), got {p[2]:g}")
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "yaw_rad", math.radians(
            check_finite("yaw_deg", math.degrees(self.yaw_rad), MAX_ANGLE_DEG)))


@dataclass(frozen=True)
class Track:
    """An ordered course. With ``closed`` the sequence is flown ``laps`` times, the return from
    the last gate to the first a segment of its own; the flight ends at the last passage."""

    name: str
    gates: tuple[Gate, ...]
    closed: bool = False
    laps: int = 1
    start: StartPose | None = None
    obstacles: tuple[Obstacle, ...] = ()
    arena: Arena | None = None
    _passages: tuple[int, ...] = field(init=False, repr=False, compare=False)
    _passage_spheres: tuple[bool, ...] = field(init=False, repr=False, compare=False)
    _arrays: dict[str, FloatArray] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_name("name", self.name, required=True)
        object.__setattr__(self, "gates", tuple(self.gates))
        if not self.gates:
            raise InvalidTrackError("gates", "a track needs at least one gate")
        if len(self.gates) > MAX_GATES:
            raise InvalidTrackError("gates", f"at most {MAX_GATES} gates, got {len(self.gates)}")
        for i, g in enumerate(self.gates):
            if not isinstance(g, Gate):
                raise InvalidTrackError(f"gates[{i}]", "must be a Gate")
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        if len(self.obstacles) > MAX_OBSTACLES:
            raise InvalidTrackError("obstacles", f"at most {MAX_OBSTACLES} obstacles, got "
                                                 f"{len(self.obstacles)}")
        for i, o in enumerate(self.obstacles):
            if not isinstance(o, Pole | Box):
                raise InvalidTrackError(f"obstacles[{i}]", "must be a Pole or a Box")
        if self.arena is not None and not isinstance(self.arena, Arena):
            raise InvalidTrackError("arena", "must be an Arena or None")
        if not isinstance(self.closed, bool):
            raise InvalidTrackError("closed", "must be true or false")
        if isinstance(self.laps, bool) or not isinstance(self.laps, int):
            raise InvalidTrackError("laps", "must be an integer")
        if not 1 <= self.laps <= MAX_LAPS:
            raise InvalidTrackError("laps", f"must be 1-{MAX_LAPS}, got {self.laps}")
        if self.laps > 1 and not self.closed:
            raise InvalidTrackError("laps", "laps > 1 needs a closed track (closed: true)")
        n = len(self.gates)
        object.__setattr__(self, "_passages", tuple(i % n for i in range(n * self.laps)))
        spheres = tuple(g.is_sphere for g in self.gates)
        object.__setattr__(self, "_passage_spheres", tuple(spheres[i] for i in self._passages))
        arrays = {
            "centres": np.array([g.position for g in self.gates], dtype=float),
            "rotations": np.array([g.rotation for g in self.gates]),
            "sizes": np.array([(g.width_m, g.height_m) for g in self.gates], dtype=float),
            "borders": np.array([g.border_m for g in self.gates], dtype=float),
        }
        passages = np.array(self._passages)
        pts = arrays["centres"][passages]
        if self.start is not None:
            pts = np.vstack([np.array(self.start.position)[None], pts])
        arrays["waypoints"] = pts
        arrays["passages"] = passages
        for a in arrays.values():
            a.setflags(write=False)
        object.__setattr__(self, "_arrays", arrays)

    @property
    def gate_centres(self) -> FloatArray:
        """Gate centres, shape (n_gates, 3), metres."""
        return self._arrays["centres"]

    @property
    def gate_rotations(self) -> FloatArray:
        """Gate -> world rotations, shape (n_gates, 3, 3)."""
        return self._arrays["rotations"]

    @property
    def gate_sizes(self) -> FloatArray:
        """(width, height) of each opening, shape (n_gates, 2), metres."""
        return self._arrays["sizes"]

    @property
    def gate_borders(self) -> FloatArray:
        """Frame width of each gate around its opening, shape (n_gates,), metres."""
        return self._arrays["borders"]

    @property
    def passage_array(self) -> np.ndarray:
        """Gate index of each passage as an int array, shape (P,)."""
        return self._arrays["passages"]

    @property
    def passage_spheres(self) -> tuple[bool, ...]:
        """For each passage, whether its gate is a sphere waypoint (computed once)."""
        return self._passage_spheres

    @property
    def passages(self) -> tuple[int, ...]:
        """Gate index of each passage, in flight order (length laps * n_gates)."""
        return self._passages

    def waypoint_positions(self) -> FloatArray:
        """Start (if any) then every passage's gate centre, shape (K, 3), metres (read-only)."""
        return self._arrays["waypoints"]

    def bounds(self, margin_m: float = 0.0) -> tuple[FloatArray, FloatArray]:
        """Axis-aligned box (lower, upper) around gates and start, widened by ``margin_m``."""
        pts = np.array([g.position for g in self.gates]
                       + ([self.start.position] if self.start else []))
        return pts.min(axis=0) - margin_m, pts.max(axis=0) + margin_m


TRACK_BOUNDS_MARGIN_M = 10.0  # without an arena: the flight stays this close to the track's box
EFFECTIVE_START_MIN_M = 2.0  # the start is at least this far behind gate 1 ...
EFFECTIVE_START_SIZES = 3.0  # ... and at least this many times its opening's larger side
EFFECTIVE_START_MIN_Z_M = 0.5  # above the ground (the drone's radius with a wide margin)
EFFECTIVE_START_ARENA_MARGIN_M = 0.5  # inside the arena's walls and ceiling


def approach_direction(track: Track) -> FloatArray:
    """Unit direction in which the flight enters the first passage, shape (3,): a rectangular
    gate's axis; for a sphere waypoint (no axis) the direction from it towards the next
    passage (its own local x if there is none or it coincides)."""
    first = track.gates[track.passages[0]]
    if not first.is_sphere:
        return first.axis
    if len(track.passages) > 1:
        d = track.gate_centres[track.passages[1]] - first.center
        n = float(np.linalg.norm(d))
        if n > 1e-9:
            return d / n
    return first.axis


def clear_of_bounds(track: Track, position: FloatArray) -> FloatArray:
    """``position`` (world, m, shape (3,)) moved at least ``EFFECTIVE_START_MIN_Z_M`` above
    the ground and ``EFFECTIVE_START_ARENA_MARGIN_M`` inside the track's arena, if any (where
    the planner puts its own points: the effective start, the hover point)."""
    pos = np.array(position, dtype=float)
    pos[2] = max(pos[2], EFFECTIVE_START_MIN_Z_M)
    if track.arena is not None:
        lo = np.array(track.arena.lower) + EFFECTIVE_START_ARENA_MARGIN_M
        hi = np.array(track.arena.upper) - EFFECTIVE_START_ARENA_MARGIN_M
        lo[2] = max(lo[2], EFFECTIVE_START_MIN_Z_M)
        pos = np.clip(pos, lo, np.maximum(lo, hi))
    return pos


def effective_start(track: Track) -> StartPose:
    """Where the flight starts, at rest: ``track.start`` if given, else the rule for a track
    without a start pose (docs/track-format.md, "Laps and passages").

    The rule: on the line through the first passage's gate along :func:`approach_direction`,
    ``d = max(2 m, 3 x the opening's larger side)`` behind its centre (a sphere waypoint:
    ``max(2 m, 3 x its diameter)``), raised to at least ``EFFECTIVE_START_MIN_Z_M`` above the
    ground and kept ``EFFECTIVE_START_ARENA_MARGIN_M`` inside an arena; heading along the
    approach direction. The drone is thus behind gate 1's plane and crosses it, so the
    referee counts the first passage like every other."""
    if track.start is not None:
        return track.start
    first = track.gates[track.passages[0]]
    axis = approach_direction(track)
    side = 2.0 * float(first.radius_m or 0.0) if first.is_sphere else max(first.width_m,
                                                                          first.height_m)
    d = max(EFFECTIVE_START_MIN_M, EFFECTIVE_START_SIZES * side)
    pos = clear_of_bounds(track, first.center - d * axis)
    yaw = math.atan2(float(axis[1]), float(axis[0])) if np.hypot(axis[0], axis[1]) > 1e-9 else 0.0
    return StartPose((float(pos[0]), float(pos[1]), float(pos[2])), yaw)


def with_effective_start(track: Track) -> Track:
    """``track`` with its start pose made explicit by :func:`effective_start` (itself if it has
    one): what the planner plans."""
    if track.start is not None:
        return track
    return replace(track, start=effective_start(track))
