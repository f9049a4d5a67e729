"""Import the track of an lsy_drone_racing level file (TOML).

lsy_drone_racing (``envs/utils.py: load_track``) builds each gate's orientation as
``scipy.spatial.transform.Rotation.from_euler("xyz", rpy)``: lower-case = extrinsic x, y, z,
which equals intrinsic z-y'-x'' with yaw = rpy[2], pitch = rpy[1], roll = rpy[0] (radians).
Gates are crossed from their local -x side to +x (``gate_passed``), the same convention as ours.
The start pose is the first ``[[env.track.drones]]`` entry (``pos``; heading = ``rpy[2]``).

Geometry of the current season (lsy_drone_racing since 23415dc, Oct 2025; see
``trackdesigner/data/tracks/SOURCES.md``, row ``lsy_drone_racing_2025_26.json``):

* gates: opening 0.4 m x 0.4 m, frame border 0.16 m (outer frame 0.72 m: ``assets/gate.xml``'s
  ``col_*`` boxes at +-0.20 ... +-0.36);
* obstacles (``[[env.track.obstacles]]``): ``pos`` is the top of a capsule of radius 0.015 m
  hanging 1.6 m below it (``assets/obstacle.xml``), i.e. down to the ground: a pole with top
  [x, y, pos_z] and radius 0.015 m;
* ``[env.track.safety_limits]`` ``pos_limit_low`` / ``pos_limit_high``, where present: the arena.
"""

from __future__ import annotations

import math
import tomllib
from typing import Any

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.geometry.frames import quat_from_euler_zyx
from trackdesigner.core.track.checks import check_layout
from trackdesigner.core.track.model import (
    MAX_ANGLE_DEG,
    MAX_COORDINATE_M,
    MAX_GATE_SIZE_M,
    MAX_GATES,
    MAX_OBSTACLES,
    Arena,
    Gate,
    Pole,
    StartPose,
    Track,
    check_name,
    error_prefix,
)
from trackdesigner.io.formats._common import MAX_TEXT_CHARS, array, join, mapping, number, vector

LSY_GATE_SIZE_M = 0.4  # the opening of lsy's gates (outer frame 0.72 m)
LSY_GATE_BORDER_M = 0.16  # (0.72 - 0.4) / 2: assets/gate.xml, the col_* boxes
LSY_POLE_RADIUS_M = 0.015  # assets/obstacle.xml: capsule radius
DEFAULT_NAME = "lsy"
MAX_ANGLE_RAD = math.radians(MAX_ANGLE_DEG)


_LIMIT_KEYS = {"lower": "pos_limit_low", "upper": "pos_limit_high"}  # arena side -> key


def _find_track(doc: dict[str, Any]) -> tuple[str, Any]:
    """The ``[env.track]`` table (or ``[track]``, or the document itself) and its path."""
    env = doc.get("env")
    if isinstance(env, dict) and "track" in env:
        return "env.track", env["track"]
    if "track" in doc:
        return "track", doc["track"]
    if "gates" in doc:
        return "", doc
    raise InvalidTrackError("env.track.gates", "missing: the file has no [[env.track.gates]] "
                                               "(is this an lsy_drone_racing level file?)")


def _rpy(path: str, table: Any, *, required: bool) -> tuple[float, float, float]:
    if "rpy" not in table:
        if required:
            raise InvalidTrackError(join(path, "rpy"), "missing required key")
        return 0.0, 0.0, 0.0
    return vector(join(path, "rpy"), table["rpy"], 3, MAX_ANGLE_RAD)


def track_from_lsy_toml(text: str, *, name: str | None = None,
                        gate_width_m: float = LSY_GATE_SIZE_M,
                        gate_height_m: float = LSY_GATE_SIZE_M,
                        gate_border_m: float = LSY_GATE_BORDER_M,
                        pole_radius_m: float = LSY_POLE_RADIUS_M) -> Track:
    """An open one-lap :class:`Track` from an lsy_drone_racing level TOML: gates, obstacles
    (as poles), start pose and, from the safety limits, the arena.

    Args:
        text: A full level file (track under ``[env.track]``) or just a track section.
        name: Track name (default "lsy"; the file has no name field).
        gate_width_m, gate_height_m: Opening of every gate, metres (lsy's gates: 0.4 x 0.4).
        gate_border_m: Frame width around the opening, metres (lsy's gates: 0.16).
        pole_radius_m: Radius of every obstacle pole, metres (lsy's: 0.015).

    Raises:
        InvalidTrackError: naming the key, e.g. ``env.track.gates[2].pos[1]``.
    """
    if not isinstance(text, str):
        raise InvalidTrackError("", f"expected TOML text, got {type(text).__name__}")
    if len(text) > MAX_TEXT_CHARS:
        raise InvalidTrackError("", f"document is {len(text)} characters, "
                                    f"the limit is {MAX_TEXT_CHARS}")
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InvalidTrackError("", f"TOML syntax error: {exc}") from None
    base, track = _find_track(doc)
    track = mapping(base, track)
    gates_path = join(base, "gates")
    if "gates" not in track:
        raise InvalidTrackError(gates_path, "missing: no [[env.track.gates]] in the file")
    raw_gates = array(gates_path, track["gates"], MAX_GATES, min_len=1)
    name = check_name("name", DEFAULT_NAME if name is None else name, required=True)
    for key, size in (("gate_width_m", gate_width_m), ("gate_height_m", gate_height_m),
                      ("gate_border_m", gate_border_m), ("pole_radius_m", pole_radius_m)):
        if number(key, size, MAX_GATE_SIZE_M) <= 0.0:
            raise InvalidTrackError(key, f"must be positive, got {size:g}")

    gates = []
    for i, raw in enumerate(raw_gates):
        path = join(gates_path, i)
        g = mapping(path, raw)
        if "pos" not in g:
            raise InvalidTrackError(join(path, "pos"), "missing required key")
        pos = vector(join(path, "pos"), g["pos"], 3, MAX_COORDINATE_M)
        roll, pitch, yaw = _rpy(path, g, required=True)
        with error_prefix(path):
            gates.append(Gate(position=pos,
                              quaternion_wxyz=tuple(quat_from_euler_zyx(yaw, pitch, roll)),
                              width_m=gate_width_m, height_m=gate_height_m, name=f"Gate{i + 1}",
                              border_m=gate_border_m))

    obstacles = []
    if "obstacles" in track:
        obstacles_path = join(base, "obstacles")
        for i, raw in enumerate(array(obstacles_path, track["obstacles"], MAX_OBSTACLES)):
            path = join(obstacles_path, i)
            o = mapping(path, raw)
            if "pos" not in o:
                raise InvalidTrackError(join(path, "pos"), "missing required key")
            top = vector(join(path, "pos"), o["pos"], 3, MAX_COORDINATE_M)  # the pole's top
            with error_prefix(path):
                obstacles.append(Pole(position=top, radius_m=pole_radius_m))

    arena = None
    if "safety_limits" in track:
        limits_path = join(base, "safety_limits")
        limits = mapping(limits_path, track["safety_limits"])
        ends = []
        for key in ("pos_limit_low", "pos_limit_high"):
            if key not in limits:
                raise InvalidTrackError(join(limits_path, key), "missing required key")
            ends.append(vector(join(limits_path, key), limits[key], 3, MAX_COORDINATE_M))
        try:
            arena = Arena(lower=ends[0], upper=ends[1])
        except InvalidTrackError as exc:  # upper[i] -> pos_limit_high[i]
            raise InvalidTrackError(join(limits_path, exc.path.replace("upper",
                                                                       "pos_limit_high")),
                                    exc.reason.replace("lower", "pos_limit_low")) from None

    start = None
    if track.get("drones"):
        drones_path = join(base, "drones")
        drones = array(drones_path, track["drones"], 1_000_000, min_len=1)
        path = join(drones_path, 0)
        d0 = mapping(path, drones[0])
        if "pos" not in d0:
            raise InvalidTrackError(join(path, "pos"), "missing required key")
        pos = vector(join(path, "pos"), d0["pos"], 3, MAX_COORDINATE_M)
        yaw = _rpy(path, d0, required=False)[2]  # at rest: only the heading is kept
        with error_prefix(path):
            start = StartPose(position=pos, yaw_rad=yaw)
    result = Track(name=name, gates=tuple(gates), closed=False, laps=1, start=start,
                   obstacles=tuple(obstacles), arena=arena)
    limits_key = join(base, "safety_limits")
    check_layout(result, position_path=lambda i: join(join(gates_path, i), "pos"),
                 arena_bound=lambda side, k: join(join(limits_key, _LIMIT_KEYS[side]), k),
                 obstacle_path=lambda j: join(join(base, "obstacles"), j))
    return result
