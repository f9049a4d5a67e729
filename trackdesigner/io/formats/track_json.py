"""The ``trackdesigner/track@1`` JSON document: reading (validated, every error with its path)
and writing.

Frames and units: positions in metres in the world frame (z up); gate orientation either as
intrinsic z-y'-x'' Euler angles in degrees (``yaw_deg``, ``pitch_deg``, ``roll_deg``) or as a
``quaternion`` [w, x, y, z]; the gate's local +x is the direction of flight. Optional per gate:
``border`` (the frame's width), ``shape: "sphere"`` with ``radius`` (a waypoint); optional at
the top: ``obstacles`` (poles and boxes) and ``arena`` (the flight volume). The writer writes
these keys only when they differ from the defaults, so older files round-trip unchanged. See
``docs/track-format.md``.
"""

from __future__ import annotations

import json
import math
from typing import Any, Final

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.geometry.frames import (
    euler_zyx_from_quat,
    quat_from_euler_zyx,
    quat_normalize,
)
from trackdesigner.core.geometry.types import quat4, vec3
from trackdesigner.core.track.checks import check_layout
from trackdesigner.core.track.model import (
    MAX_ANGLE_DEG,
    MAX_COORDINATE_M,
    MAX_GATE_SIZE_M,
    MAX_GATES,
    MAX_LAPS,
    MAX_OBSTACLES,
    Arena,
    Box,
    Gate,
    Obstacle,
    Pole,
    StartPose,
    Track,
    check_name,
    error_prefix,
)
from trackdesigner.io.formats._common import (
    MAX_TEXT_CHARS,
    array,
    check_keys,
    integer,
    mapping,
    number,
    type_name,
    vector,
)

TRACK_FORMAT: Final = "trackdesigner/track@1"
DEFAULT_GATE_SIZE_M = 1.5
DEFAULT_BORDER_M = 0.1
MAX_QUATERNION_COMPONENT = 1.0e6
IDENTITY_WXYZ = (1.0, 0.0, 0.0, 0.0)

TRACK_KEYS = ("format", "name", "closed", "laps", "start", "gates", "obstacles", "arena")
GATE_KEYS = ("name", "position", "yaw_deg", "pitch_deg", "roll_deg", "quaternion", "width",
             "height", "border", "shape", "radius")
GATE_SHAPES = ("rectangle", "sphere")
START_KEYS = ("position", "yaw_deg")
POLE_KEYS = ("kind", "position", "radius")
BOX_KEYS = ("kind", "position", "size", "yaw_deg")
ARENA_KEYS = ("lower", "upper")
EULER_KEYS = ("yaw_deg", "pitch_deg", "roll_deg")


def euler_zyx_deg_from_quat(q_wxyz: Any) -> tuple[float, float, float]:
    """(yaw, pitch, roll) in degrees, intrinsic z-y'-x'', of a wxyz quaternion."""
    return vec3(math.degrees(a) for a in euler_zyx_from_quat(q_wxyz))


ROTATION_TOLERANCE = 1.0e-15  # written angles reproduce the stored quaternion to this


def _quat_of_degrees(yaw: float, pitch: float, roll: float) -> tuple[float, ...]:
    """``quat_from_euler_zyx`` in plain floats (the candidates of :func:`short_angles_deg`)."""
    y, p, r = (math.radians(a) / 2 for a in (yaw, pitch, roll))
    cy, sy, cp, sp, cr, sr = (math.cos(y), math.sin(y), math.cos(p), math.sin(p),
                              math.cos(r), math.sin(r))
    q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
         cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)
    n = math.sqrt(sum(c * c for c in q))
    return tuple(c / n for c in q)


def short_angles_deg(q_wxyz: Any) -> tuple[float, float, float]:
    """(yaw, pitch, roll) in degrees with the fewest significant digits that still give the
    gate's rotation to ``ROTATION_TOLERANCE``: a gate read as ``yaw_deg: 23.1`` is written as
    23.1, not 23.099999999999998; a rotation that needs every digit keeps them."""
    exact = euler_zyx_deg_from_quat(q_wxyz)
    q = tuple(float(c) for c in q_wxyz)
    for digits in range(1, 17):
        angles = tuple(float(f"{a:.{digits}g}") for a in exact)
        c = _quat_of_degrees(*angles)
        if (max(abs(a - b) for a, b in zip(c, q, strict=True)) <= ROTATION_TOLERANCE
                or max(abs(a + b) for a, b in zip(c, q, strict=True)) <= ROTATION_TOLERANCE):
            return vec3(angles)
    return exact


def short_degrees(angle_rad: float) -> float:
    """``math.degrees(angle_rad)`` with the fewest digits whose radians are ``angle_rad``."""
    exact = math.degrees(angle_rad)
    for digits in range(1, 17):
        candidate = float(f"{exact:.{digits}g}")
        if math.radians(candidate) == angle_rad:
            return candidate
    return exact


def _positive(path: str, value: object, limit: float) -> float:
    v = number(path, value, limit)
    if v <= 0.0:
        raise InvalidTrackError(path, f"must be positive, got {v:g}")
    return v


def _gate_from_dict(path: str, doc: object) -> Gate:
    g = mapping(path, doc)
    check_keys(path, g, GATE_KEYS, required=("position",))
    shape = g.get("shape", "rectangle")
    if shape not in GATE_SHAPES:
        shown = repr(shape)[:40] if isinstance(shape, str) else type_name(shape)
        raise InvalidTrackError(f"{path}.shape", f"must be \"rectangle\" or \"sphere\", "
                                                 f"got {shown}")
    radius = None
    if shape == "sphere":
        if "radius" not in g:
            raise InvalidTrackError(f"{path}.radius", "missing: a sphere gate needs a radius")
        radius = _positive(f"{path}.radius", g["radius"], MAX_GATE_SIZE_M)
    elif "radius" in g:
        raise InvalidTrackError(f"{path}.radius",
                                "only a sphere gate (\"shape\": \"sphere\") has a radius")
    position = vector(f"{path}.position", g["position"], 3, MAX_COORDINATE_M)
    if "quaternion" in g:
        given = [k for k in EULER_KEYS if k in g]
        if given:
            raise InvalidTrackError(f"{path}.quaternion",
                                    f"give either quaternion or yaw/pitch/roll, not both "
                                    f"(also given: {', '.join(given)})")
        q = vector(f"{path}.quaternion", g["quaternion"], 4, MAX_QUATERNION_COMPONENT)
        try:
            quat = tuple(float(x) for x in quat_normalize(q))
        except ValueError:
            raise InvalidTrackError(f"{path}.quaternion",
                                    "must not be the zero quaternion") from None
    else:
        yaw, pitch, roll = (math.radians(number(f"{path}.{k}", g.get(k, 0.0), MAX_ANGLE_DEG))
                            for k in EULER_KEYS)
        quat = tuple(float(x) for x in quat_from_euler_zyx(yaw, pitch, roll))
    sizes = [_positive(f"{path}.{key}", g.get(key, DEFAULT_GATE_SIZE_M), MAX_GATE_SIZE_M)
             for key in ("width", "height")]
    border = _positive(f"{path}.border", g.get("border", DEFAULT_BORDER_M), MAX_GATE_SIZE_M)
    name = check_name(f"{path}.name", g.get("name"), required=False)
    with error_prefix(path):
        return Gate(position=position, quaternion_wxyz=quat4(quat),
                    width_m=sizes[0], height_m=sizes[1], name=name, border_m=border,
                    shape="sphere" if shape == "sphere" else "rectangle", radius_m=radius)


def _start_from_dict(doc: object) -> StartPose:
    s = mapping("start", doc)
    check_keys("start", s, START_KEYS, required=("position",))
    position = vector("start.position", s["position"], 3, MAX_COORDINATE_M)
    yaw_deg = number("start.yaw_deg", s.get("yaw_deg", 0.0), MAX_ANGLE_DEG)
    with error_prefix("start"):
        return StartPose(position=position, yaw_rad=math.radians(yaw_deg))


def _obstacle_from_dict(path: str, doc: object) -> Obstacle:
    o = mapping(path, doc)
    if "kind" not in o:
        raise InvalidTrackError(f"{path}.kind", "missing required key (\"pole\" or \"box\")")
    kind = o["kind"]
    if kind == "pole":
        check_keys(path, o, POLE_KEYS, required=POLE_KEYS)
        top = vector(f"{path}.position", o["position"], 3, MAX_COORDINATE_M)
        radius = _positive(f"{path}.radius", o["radius"], MAX_GATE_SIZE_M)
        with error_prefix(path):
            return Pole(position=top, radius_m=radius)
    if kind == "box":
        check_keys(path, o, BOX_KEYS, required=("kind", "position", "size"))
        centre = vector(f"{path}.position", o["position"], 3, MAX_COORDINATE_M)
        size = vector(f"{path}.size", o["size"], 3, MAX_COORDINATE_M)
        for i, v in enumerate(size):
            if v <= 0.0:
                raise InvalidTrackError(f"{path}.size[{i}]", f"must be positive, got {v:g}")
        yaw_deg = number(f"{path}.yaw_deg", o.get("yaw_deg", 0.0), MAX_ANGLE_DEG)
        with error_prefix(path):
            return Box(center=centre, size=size, yaw_rad=math.radians(yaw_deg))
    shown = repr(kind)[:40] if isinstance(kind, str) else type_name(kind)
    raise InvalidTrackError(f"{path}.kind", f"must be \"pole\" or \"box\", got {shown}")


def _arena_from_dict(doc: object) -> Arena:
    a = mapping("arena", doc)
    check_keys("arena", a, ARENA_KEYS, required=ARENA_KEYS)
    lower = vector("arena.lower", a["lower"], 3, MAX_COORDINATE_M)
    upper = vector("arena.upper", a["upper"], 3, MAX_COORDINATE_M)
    with error_prefix("arena"):
        return Arena(lower=lower, upper=upper)


def track_from_dict(doc: object) -> Track:
    """A validated :class:`Track` from a parsed ``trackdesigner/track@1`` document.

    Raises:
        InvalidTrackError: naming the offending field, e.g. ``gates[3].position[1]``.
    """
    d = mapping("", doc)
    check_keys("", d, TRACK_KEYS, required=("name", "gates"))
    if "format" in d:
        fmt = d["format"]
        if fmt != TRACK_FORMAT:
            shown = repr(fmt) if isinstance(fmt, str) else type_name(fmt)
            raise InvalidTrackError("format", f"unsupported format {shown[:80]} "
                                              f"(expected {TRACK_FORMAT!r})")
    name = check_name("name", d["name"], required=True)
    closed = d.get("closed", False)
    if not isinstance(closed, bool):
        raise InvalidTrackError("closed", f"must be true or false, got {type_name(closed)}")
    laps = integer("laps", d.get("laps", 1), 1, MAX_LAPS)
    if laps > 1 and not closed:
        raise InvalidTrackError("laps", "laps > 1 needs a closed track (closed: true)")
    start = _start_from_dict(d["start"]) if d.get("start") is not None else None
    raw_gates = array("gates", d["gates"], MAX_GATES, min_len=1)
    gates = tuple(_gate_from_dict(f"gates[{i}]", g) for i, g in enumerate(raw_gates))
    raw_obstacles = array("obstacles", d.get("obstacles", []), MAX_OBSTACLES)
    obstacles = tuple(_obstacle_from_dict(f"obstacles[{i}]", o)
                      for i, o in enumerate(raw_obstacles))
    arena = _arena_from_dict(d["arena"]) if d.get("arena") is not None else None
    track = Track(name=name, gates=gates, closed=closed, laps=laps,
                  start=start, obstacles=obstacles, arena=arena)
    check_layout(track)  # a gate outside the arena or blocked by an obstacle
    return track


def gate_to_dict(gate: Gate) -> dict[str, Any]:
    """One gate as written in track@1: orientation as yaw/pitch/roll in degrees; ``border``
    only when not the default. A sphere gate as ``shape``, ``radius``, and its (unused)
    orientation, sizes and border only where they differ from the defaults."""
    yaw, pitch, roll = short_angles_deg(gate.quaternion_wxyz)
    out: dict[str, Any] = {}
    if gate.name is not None:
        out["name"] = gate.name
    out["position"] = [float(x) for x in gate.position]
    sphere = gate.shape == "sphere"
    if sphere:
        out.update(shape="sphere", radius=float(gate.radius_m or 0.0))
    if not sphere or tuple(gate.quaternion_wxyz) != IDENTITY_WXYZ:
        out.update(yaw_deg=yaw, pitch_deg=pitch, roll_deg=roll)
    if not sphere or (gate.width_m, gate.height_m) != (DEFAULT_GATE_SIZE_M, DEFAULT_GATE_SIZE_M):
        out.update(width=float(gate.width_m), height=float(gate.height_m))
    if gate.border_m != DEFAULT_BORDER_M:
        out["border"] = float(gate.border_m)
    return out


def obstacle_to_dict(obstacle: Obstacle) -> dict[str, Any]:
    """One obstacle as written in track@1 (a box's yaw in degrees, always written)."""
    if isinstance(obstacle, Pole):
        return {"kind": "pole", "position": [float(x) for x in obstacle.position],
                "radius": float(obstacle.radius_m)}
    return {"kind": "box", "position": [float(x) for x in obstacle.center],
            "size": [float(x) for x in obstacle.size],
            "yaw_deg": short_degrees(obstacle.yaw_rad)}


def track_to_dict(track: Track) -> dict[str, Any]:
    """A ``trackdesigner/track@1`` document (JSON-ready: only dicts, lists, str, float, int,
    bool) of ``track``; ``track_from_dict`` of it rebuilds the track (rotations to ~1e-15)."""
    out: dict[str, Any] = {"format": TRACK_FORMAT, "name": track.name, "closed": track.closed,
                           "laps": track.laps}
    if track.start is not None:
        out["start"] = {"position": [float(x) for x in track.start.position],
                        "yaw_deg": short_degrees(track.start.yaw_rad)}
    out["gates"] = [gate_to_dict(g) for g in track.gates]
    if track.obstacles:
        out["obstacles"] = [obstacle_to_dict(o) for o in track.obstacles]
    if track.arena is not None:
        out["arena"] = {"lower": [float(x) for x in track.arena.lower],
                        "upper": [float(x) for x in track.arena.upper]}
    return out


def _refuse_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise InvalidTrackError(key, "duplicate key")
        out[key] = value
    return out


def parse_json_text(text: str, error: type[Exception] = InvalidTrackError,
                    max_chars: int = MAX_TEXT_CHARS) -> object:
    """``json.loads`` with size/depth limits and duplicate keys refused, errors as ``error``."""
    if not isinstance(text, str):
        raise error("", f"expected text, got {type(text).__name__}")
    if len(text) > max_chars:
        raise error("", f"document is {len(text)} characters, the limit is {max_chars}")
    try:
        return json.loads(text, object_pairs_hook=_refuse_duplicates)
    except InvalidTrackError as exc:
        raise error(exc.path, exc.reason) from None
    except json.JSONDecodeError as exc:
        raise error("", f"not valid JSON: {exc.msg} (line {exc.lineno}, "
                        f"column {exc.colno})") from None
    except (ValueError, RecursionError) as exc:  # e.g. a 5,000-digit integer, deep nesting
        raise error("", f"not valid JSON: {str(exc)[:200]}") from None


def track_from_json_text(text: str) -> Track:
    """:func:`track_from_dict` of JSON text (syntax errors as InvalidTrackError too)."""
    return track_from_dict(parse_json_text(text))


def track_to_json_text(track: Track) -> str:
    """Pretty-printed JSON of :func:`track_to_dict`, ending in a newline."""
    return json.dumps(track_to_dict(track), indent=2, allow_nan=False) + "\n"

