"""Edits of a :class:`Track` as the designer's panel makes them: pure functions, Track -> Track.

Frames and units: world z-up, metres; angles in degrees only where the name says so
(``yaw_pitch_roll_deg``, the panel's unit). Every function validates through the
:class:`Gate`/:class:`Track` constructors, so a bad value raises :class:`InvalidTrackError`
naming the field, and the input track is never changed.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from typing import Any, cast

import numpy as np

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.geometry.frames import quat_from_euler_zyx
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.track.model import MAX_GATES, Gate, StartPose, Track

NEW_GATE_SPACING_M = 8.0  # a gate added after the last one of an open track: this far ahead


def _vec3(values: Iterable[Any]) -> tuple[float, float, float]:
    """``values`` as a tuple of floats; its length is checked by ``Gate``, as a position's."""
    return cast("tuple[float, float, float]", tuple(float(x) for x in values))


def _quat(values: Iterable[Any]) -> tuple[float, float, float, float]:
    """``values`` as a tuple of floats; its length is checked by ``Gate``, as a quaternion's."""
    return cast("tuple[float, float, float, float]", tuple(float(x) for x in values))


def _check_index(track: Track, i: int) -> None:
    if not 0 <= i < len(track.gates):
        raise InvalidTrackError("gates", f"no gate {i} (the track has {len(track.gates)})")


def _with_gates(track: Track, gates: list[Gate]) -> Track:
    return dataclasses.replace(track, gates=tuple(gates))


def unique_gate_name(track: Track) -> str:
    """``G<n>`` with the smallest n no gate of ``track`` is named."""
    taken = {g.name for g in track.gates}
    n = len(track.gates)
    while f"G{n}" in taken:
        n += 1
    return f"G{n}"


def add_gate_after(track: Track, i: int) -> Track:
    """A new gate after gate ``i``: half-way to the next gate (the first one on a closed
    track), facing from gate ``i`` to it, level; after the last gate of an open track,
    ``NEW_GATE_SPACING_M`` ahead along gate ``i``'s axis with its orientation. The size is
    gate ``i``'s."""
    _check_index(track, i)
    if len(track.gates) >= MAX_GATES:
        raise InvalidTrackError("gates", f"at most {MAX_GATES} gates")
    g = track.gates[i]
    n = len(track.gates)
    if i + 1 < n or (track.closed and n > 1):
        nxt = track.gates[(i + 1) % n]
        a, b = np.array(g.position), np.array(nxt.position)
        d = b - a
        yaw = (math.atan2(d[1], d[0]) if np.hypot(d[0], d[1]) > 1e-9
               else math.radians(g.yaw_pitch_roll_deg[0]))
        position = (a + b) / 2.0
        if np.linalg.norm(d) < 1e-9:  # the next gate is at the same place
            position = a + g.axis * NEW_GATE_SPACING_M / 2.0
        wxyz = quat_from_euler_zyx(yaw, 0.0, 0.0)
    else:
        position = np.array(g.position) + g.axis * NEW_GATE_SPACING_M
        wxyz = np.array(g.quaternion_wxyz)
    new = Gate(position=_vec3(position),
               quaternion_wxyz=_quat(wxyz), width_m=g.width_m,
               height_m=g.height_m, name=unique_gate_name(track), border_m=g.border_m,
               shape=g.shape, radius_m=g.radius_m)
    gates = list(track.gates)
    gates.insert(i + 1, new)
    return _with_gates(track, gates)


def delete_gate(track: Track, i: int) -> Track:
    """``track`` without gate ``i`` (a track keeps at least one gate)."""
    _check_index(track, i)
    if len(track.gates) == 1:
        raise InvalidTrackError("gates", "cannot delete the only gate")
    gates = list(track.gates)
    del gates[i]
    return _with_gates(track, gates)


def move_gate_in_order(track: Track, i: int, delta: int) -> Track:
    """Gate ``i`` moved ``delta`` places in the course order (-1: earlier, +1: later)."""
    _check_index(track, i)
    j = i + delta
    if not 0 <= j < len(track.gates):
        raise InvalidTrackError("gates", f"gate {i} cannot move to place {j}")
    gates = list(track.gates)
    gates.insert(j, gates.pop(i))
    return _with_gates(track, gates)


def move_gate(track: Track, i: int, position: FloatArray, wxyz: FloatArray) -> Track:
    """``track`` with gate ``i`` at ``position`` (world m, (3,)) turned to ``wxyz`` (what a
    gizmo carries)."""
    _check_index(track, i)
    gates = list(track.gates)
    gates[i] = dataclasses.replace(gates[i], position=_vec3(position),
                                   quaternion_wxyz=_quat(wxyz))
    return _with_gates(track, gates)


def set_gate(track: Track, i: int, *, position: Sequence[float] | None = None,
             yaw_pitch_roll_deg: Sequence[float] | None = None,
             width_m: float | None = None, height_m: float | None = None,
             name: str | None = None) -> Track:
    """Gate ``i`` with the given fields replaced (None: kept). ``yaw_pitch_roll_deg`` is the
    Z-Y-X Euler angles of the track format, degrees."""
    _check_index(track, i)
    g = track.gates[i]
    changes: dict[str, Any] = {}  # Gate fields, checked by Gate
    if position is not None:
        changes["position"] = _vec3(position)
    if yaw_pitch_roll_deg is not None:
        y, p, r = (math.radians(float(a)) for a in yaw_pitch_roll_deg)
        changes["quaternion_wxyz"] = _quat(quat_from_euler_zyx(y, p, r))
    if width_m is not None:
        changes["width_m"] = float(width_m)
    if height_m is not None:
        changes["height_m"] = float(height_m)
    if name is not None:
        changes["name"] = name
    gates = list(track.gates)
    gates[i] = dataclasses.replace(g, **changes)  # validated by Gate again
    return _with_gates(track, gates)


def set_course(track: Track, *, closed: bool, laps: int) -> Track:
    """``track`` flown as a closed loop (``laps`` times) or open (one lap)."""
    return dataclasses.replace(track, closed=closed, laps=laps)


def set_start(track: Track, position: Sequence[float] | None,
              yaw_rad: float = 0.0) -> Track:
    """``track`` taking off at rest from ``position`` (world m) with heading ``yaw_rad``
    (None: no start pose, the flight starts on the trajectory)."""
    start = (StartPose(position=cast("tuple[float, float, float]", position),  # checked there
                       yaw_rad=yaw_rad) if position is not None else None)
    return dataclasses.replace(track, start=start)


def rename_track(track: Track, name: str) -> Track:
    """``track`` named ``name``."""
    return dataclasses.replace(track, name=name)
