"""The ``trackdesigner/track@1`` JSON document: reading (validated, every error with its path)
and writing.

Frames and units: positions in metres in the world frame (z up); gate orientation either as
intrinsic z-y'-x'' Euler angles in degrees (``yaw_deg``, ``pitch_deg``, ``roll_deg``) or as a
``quaternion`` [w, x, y, z]; the gate's local +x is the direction of flight. See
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
from trackdesigner.core.track.model import (
    MAX_ANGLE_DEG,
    MAX_COORDINATE_M,
    MAX_GATE_SIZE_M,
    MAX_GATES,
    MAX_LAPS,
    Gate,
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
MAX_QUATERNION_COMPONENT = 1.0e6

TRACK_KEYS = ("format", "name", "closed", "laps", "start", "gates")
GATE_KEYS = ("name", "position", "yaw_deg", "pitch_deg", "roll_deg", "quaternion", "width",
             "height")
START_KEYS = ("position", "yaw_deg")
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


def _gate_from_dict(path: str, doc: object) -> Gate:
    g = mapping(path, doc)
    check_keys(path, g, GATE_KEYS, required=("position",))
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
    sizes = []
    for key in ("width", "height"):
        v = number(f"{path}.{key}", g.get(key, DEFAULT_GATE_SIZE_M), MAX_GATE_SIZE_M)
        if v <= 0.0:
            raise InvalidTrackError(f"{path}.{key}", f"must be positive, got {v:g}")
        sizes.append(v)
    name = check_name(f"{path}.name", g.get("name"), required=False)
    with error_prefix(path):
        return Gate(position=position, quaternion_wxyz=quat4(quat),
                    width_m=sizes[0], height_m=sizes[1], name=name)


def _start_from_dict(doc: object) -> StartPose:
    s = mapping("start", doc)
    check_keys("start", s, START_KEYS, required=("position",))
    position = vector("start.position", s["position"], 3, MAX_COORDINATE_M)
    yaw_deg = number("start.yaw_deg", s.get("yaw_deg", 0.0), MAX_ANGLE_DEG)
    with error_prefix("start"):
        return StartPose(position=position, yaw_rad=math.radians(yaw_deg))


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
    return Track(name=name, gates=gates, closed=closed, laps=laps,
                 start=start)


def gate_to_dict(gate: Gate) -> dict[str, Any]:
    """One gate as written in track@1: orientation as yaw/pitch/roll in degrees."""
    yaw, pitch, roll = short_angles_deg(gate.quaternion_wxyz)
    out: dict[str, Any] = {}
    if gate.name is not None:
        out["name"] = gate.name
    out.update(position=[float(x) for x in gate.position], yaw_deg=yaw, pitch_deg=pitch,
               roll_deg=roll, width=float(gate.width_m), height=float(gate.height_m))
    return out


def track_to_dict(track: Track) -> dict[str, Any]:
    """A ``trackdesigner/track@1`` document (JSON-ready: only dicts, lists, str, float, int,
    bool) of ``track``; ``track_from_dict`` of it rebuilds the track (rotations to ~1e-15)."""
    out: dict[str, Any] = {"format": TRACK_FORMAT, "name": track.name, "closed": track.closed,
                           "laps": track.laps}
    if track.start is not None:
        out["start"] = {"position": [float(x) for x in track.start.position],
                        "yaw_deg": short_degrees(track.start.yaw_rad)}
    out["gates"] = [gate_to_dict(g) for g in track.gates]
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

