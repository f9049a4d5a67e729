"""Import the track of an lsy_drone_racing level file (TOML).

lsy_drone_racing (``envs/utils.py: load_track``) builds each gate's orientation as
``scipy.spatial.transform.Rotation.from_euler("xyz", rpy)``: lower-case = extrinsic x, y, z,
which equals intrinsic z-y'-x'' with yaw = rpy[2], pitch = rpy[1], roll = rpy[0] (radians).
Gates are crossed from their local -x side to +x (``gate_passed``), the same convention as ours.
The start pose is the first ``[[env.track.drones]]`` entry (``pos``; heading = ``rpy[2]``).
Obstacles (``[[env.track.obstacles]]``) are not part of a trackdesigner track and are ignored.
"""

from __future__ import annotations

import math
import tomllib
from typing import Any

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.geometry.frames import quat_from_euler_zyx
from trackdesigner.core.track.model import (
    MAX_ANGLE_DEG,
    MAX_COORDINATE_M,
    MAX_GATE_SIZE_M,
    MAX_GATES,
    Gate,
    StartPose,
    Track,
    check_name,
    error_prefix,
)
from trackdesigner.io.formats._common import MAX_TEXT_CHARS, array, join, mapping, number, vector

LSY_GATE_SIZE_M = 0.4  # the opening of lsy's gates (outer frame 0.72 m)
DEFAULT_NAME = "lsy"
MAX_ANGLE_RAD = math.radians(MAX_ANGLE_DEG)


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
                        gate_height_m: float = LSY_GATE_SIZE_M) -> Track:
    """An open one-lap :class:`Track` from an lsy_drone_racing level TOML.

    Args:
        text: A full level file (track under ``[env.track]``) or just a track section.
        name: Track name (default "lsy"; the file has no name field).
        gate_width_m, gate_height_m: Opening of every gate, metres (lsy's gates: 0.4 x 0.4).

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
    for key, size in (("gate_width_m", gate_width_m), ("gate_height_m", gate_height_m)):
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
                              width_m=gate_width_m, height_m=gate_height_m, name=f"Gate{i + 1}"))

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
    return Track(name=name, gates=tuple(gates), closed=False, laps=1, start=start)
