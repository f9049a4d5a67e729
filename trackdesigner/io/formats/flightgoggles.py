"""Import a FlightGoggles challenge (course order + start pose) and its gate library (corners).

The challenge YAML holds ``gate_names`` (course order), ``flightgoggles_uav_dynamics.init_pose``
= [x, y, z, qx, qy, qz, qw] (metres, world z-up; scalar-last quaternion) and optionally
``challenge_name``. The gate library maps ``GateN`` to ``nominal_location``: four corners
[x, y, z] in metres, in no reliable order. Each gate's pose is fitted from its corners:

* centre = mean of the corners; plane normal = singular vector of least variance (SVD);
* width axis (local y) = the rectangle's edge direction that is most horizontal, local z the
  in-plane axis pointing up as much as possible (edges are the 4 shortest of the 6 corner-pair
  vectors: the 2 longest are the diagonals; edges, unlike principal axes, also work for squares);
* width/height = extents of the corners along local y/z;
* direction of flight (local +x = ± normal): the sign for which +x points from the previous gate
  (the start, for the first gate) to the next one; for the last gate, from the previous gate to it.

The gate library gives the four corners of the opening (IR markers) and no frame width, so every
gate keeps the default ``border_m`` (0.1 m); FlightGoggles has no obstacles or arena file either.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import yaml

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.geometry.frames import (
    euler_zyx_from_quat,
    quat_from_rotmat,
    quat_wxyz_from_xyzw,
)
from trackdesigner.core.geometry.types import quat4, vec3
from trackdesigner.core.track.model import (
    MAX_COORDINATE_M,
    MAX_GATES,
    Gate,
    StartPose,
    Track,
    check_name,
    error_prefix,
)
from trackdesigner.io.formats._common import (
    MAX_TEXT_CHARS,
    array,
    join,
    mapping,
    type_name,
    vector,
)

DEFAULT_NAME = "flightgoggles"
MIN_EDGE_M = 1e-3  # corners closer than 1 mm, or collinear within that, are degenerate
MAX_NON_PLANARITY = 0.25  # least / middle singular value above this: corners not in a plane


def _load_yaml(text: str, what: str) -> Any:
    if not isinstance(text, str):
        raise InvalidTrackError(what, f"expected YAML text, got {type(text).__name__}")
    if len(text) > MAX_TEXT_CHARS:
        raise InvalidTrackError(what, f"document is {len(text)} characters, "
                                      f"the limit is {MAX_TEXT_CHARS}")
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        where = ""
        mark = getattr(exc, "problem_mark", None)
        if mark is not None:
            where = f" (line {mark.line + 1}, column {mark.column + 1})"
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise InvalidTrackError(what, f"YAML syntax error: {problem}{where}") from None
    except RecursionError:
        raise InvalidTrackError(what, "YAML nested too deeply") from None


def _yaml_vector(path: str, value: object, length: int) -> tuple[float, ...]:
    """:func:`vector`, with a hint for YAML 1.1's exponents-without-a-dot read as strings."""
    try:
        return vector(path, value, length, MAX_COORDINATE_M)
    except InvalidTrackError as exc:
        items = value if isinstance(value, list) else []
        bad = [x for x in items if isinstance(x, str)]
        if bad and exc.reason.startswith("must be a number"):
            try:
                float(bad[0])
            except ValueError:
                raise exc from None
            raise InvalidTrackError(exc.path, f"{exc.reason} {bad[0]!r}: YAML 1.1 reads "
                                              f"'1e5' as text, write 1.0e+5") from None
        raise


def gate_frame_from_corners(path: str, corners: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Centre (3,), rotation columns [normal, width axis, height axis] (3, 3) with an arbitrary
    normal sign, width and height (m), of a gate given 4 corners (4, 3) in any order."""
    centre = corners.mean(axis=0)
    offsets = corners - centre
    _, sing, vt = np.linalg.svd(offsets)
    if sing[1] < MIN_EDGE_M:
        raise InvalidTrackError(path, "degenerate corners: they do not span a plane "
                                      "(coincident or collinear)")
    if sing[2] > MAX_NON_PLANARITY * sing[1]:
        raise InvalidTrackError(path, "degenerate corners: they do not lie in a plane")
    normal = vt[2]
    pairs = [corners[j] - corners[i] for i, j in itertools.combinations(range(4), 2)]
    pairs = [p - np.dot(p, normal) * normal for p in pairs]  # projected into the plane
    lengths = np.array([np.linalg.norm(p) for p in pairs])
    if lengths.min() < MIN_EDGE_M:
        raise InvalidTrackError(path, "degenerate corners: two corners coincide")
    edges = [pairs[k] / lengths[k] for k in np.argsort(lengths)[:4]]
    # The most horizontal edge (for a horizontal gate, any edge: the first of the shortest).
    ref = min(edges, key=lambda e: abs(e[2]))
    # Average the edges parallel to ref (sign-aligned) for robustness to slightly skewed quads.
    perp = np.cross(normal, ref)
    width_axis = sum((np.sign(np.dot(e, ref)) * e for e in edges
                      if abs(np.dot(e, ref)) >= abs(np.dot(e, perp))), np.zeros(3))
    width_axis -= np.dot(width_axis, normal) * normal
    width_axis /= np.linalg.norm(width_axis)
    height_axis = np.cross(normal, width_axis)
    rot = np.column_stack([normal, width_axis, height_axis])
    width = float(np.ptp(offsets @ width_axis))
    height = float(np.ptp(offsets @ height_axis))
    return centre, rot, width, height


def _orient(rot: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Flip the normal so that +x follows ``direction``; keep right-handed with z up-ish."""
    x = rot[:, 0] * (-1.0 if np.dot(rot[:, 0], direction) < 0.0 else 1.0)
    y = rot[:, 1]
    z = np.cross(x, y)
    if z[2] < 0.0:
        y, z = -y, -z
    return np.column_stack([x, y, z])


def _start_from_challenge(challenge: Any) -> StartPose | None:
    dyn_path = "flightgoggles_uav_dynamics"
    dyn = challenge.get(dyn_path)
    if dyn is None:
        return None
    dyn = mapping(dyn_path, dyn)
    if dyn.get("init_pose") is None:
        return None
    pose = _yaml_vector(join(dyn_path, "init_pose"), dyn["init_pose"], 7)
    try:
        q = quat_wxyz_from_xyzw(pose[3:])
    except ValueError:
        raise InvalidTrackError(join(dyn_path, "init_pose"),
                                "quaternion [qx, qy, qz, qw] must not be zero") from None
    yaw, _, _ = euler_zyx_from_quat(q)  # at rest: only the heading of the pose is kept
    return StartPose(position=vec3(pose[:3]), yaw_rad=yaw)


def _corners(name: str, library: Any) -> np.ndarray:
    entry = mapping(name, library[name])
    path = join(name, "nominal_location")
    if "nominal_location" not in entry:
        raise InvalidTrackError(path, "missing required key")
    raw = entry["nominal_location"]
    if not isinstance(raw, list) or len(raw) != 4:
        got = f"{len(raw)} items" if isinstance(raw, list) else type_name(raw)
        raise InvalidTrackError(path, f"must be a list of 4 corners [x, y, z], got {got}")
    return np.array([_yaml_vector(join(path, i), c, 3) for i, c in enumerate(raw)])


def track_from_flightgoggles(challenge_yaml_text: str, gate_library_yaml_text: str, *,
                             name: str | None = None) -> Track:
    """An open one-lap :class:`Track` from a FlightGoggles challenge and its gate library.

    Args:
        challenge_yaml_text: The challenge file (``gate_names``, ``flightgoggles_uav_dynamics``).
        gate_library_yaml_text: The gate library (``GateN: {nominal_location: [...]}``).
        name: Track name; default the challenge's ``challenge_name``, else "flightgoggles".

    Raises:
        InvalidTrackError: naming the key (e.g. ``gate_names[2]``, ``Gate9.nominal_location``).
    """
    challenge = mapping("", _load_yaml(challenge_yaml_text, "challenge"))
    library = mapping("", _load_yaml(gate_library_yaml_text, "gate library"))
    if "gate_names" not in challenge:
        raise InvalidTrackError("gate_names", "missing required key (the course order)")
    order = array("gate_names", challenge["gate_names"], MAX_GATES, min_len=1)
    for i, gate_name in enumerate(order):
        if not isinstance(gate_name, str):
            raise InvalidTrackError(f"gate_names[{i}]", f"must be a string, "
                                                        f"got {type_name(gate_name)}")
        if gate_name not in library:
            raise InvalidTrackError(f"gate_names[{i}]",
                                    f"gate {gate_name!r} is not in the gate library")
    if name is None:
        name = check_name("challenge_name", challenge.get("challenge_name", DEFAULT_NAME),
                          required=True)
    else:
        name = check_name("name", name, required=True)
    start = _start_from_challenge(challenge)

    fits = {g: gate_frame_from_corners(join(g, "nominal_location"), _corners(g, library))
            for g in dict.fromkeys(order)}
    centres = [fits[g][0] for g in order]
    gates = []
    for i, gate_name in enumerate(order):
        centre, rot, width, height = fits[gate_name]
        if i == 0:
            prev = np.array(start.position) if start is not None else centre
        else:
            prev = centres[i - 1]
        nxt = centres[i + 1] if i + 1 < len(order) else centre
        frame = _orient(rot, nxt - prev)
        with error_prefix(join(gate_name, "nominal_location")):
            gates.append(Gate(position=vec3(centre),
                              quaternion_wxyz=quat4(quat_from_rotmat(frame)),
                              width_m=width, height_m=height, name=gate_name))
    return Track(name=name, gates=tuple(gates), closed=False, laps=1, start=start)



CHALLENGE, GATE_LIBRARY = "challenge", "gate library"


def flightgoggles_role(yaml_text: str) -> str:
    """Which half of a FlightGoggles pair ``yaml_text`` is: :data:`CHALLENGE` (it has
    ``gate_names``) or :data:`GATE_LIBRARY` (some entry is ``GateN: {nominal_location: ...}``).

    Raises:
        InvalidTrackError: (path "") a YAML syntax error, an empty file, not a mapping, or
            neither half.
    """
    doc = _load_yaml(yaml_text, "")
    if doc is None:
        raise InvalidTrackError("", "the file is empty")
    if not isinstance(doc, dict):
        raise InvalidTrackError("", f"must be a YAML mapping (a FlightGoggles challenge or gate "
                                    f"library), got {type(doc).__name__}")
    if "gate_names" in doc:
        return CHALLENGE
    if any(isinstance(v, dict) and "nominal_location" in v for v in doc.values()):
        return GATE_LIBRARY
    raise InvalidTrackError("", "neither a FlightGoggles challenge (no gate_names) nor a gate "
                                "library (no 'GateN: {nominal_location: ...}' entries)")
