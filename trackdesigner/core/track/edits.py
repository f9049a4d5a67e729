"""Edits of a :class:`Track` as the designer's panel makes them: pure functions, Track -> Track.

Frames and units: world z-up, metres; angles in degrees only where the name says so
(``yaw_pitch_roll_deg``, the panel's unit). Every function validates through the
:class:`Gate`/:class:`Track` constructors, so a bad value raises :class:`InvalidTrackError`
naming the field, and the input track is never changed.

Gate names: where the names number the gates by their place (:func:`gate_numbering`: "G1",
"G2", ... in course order), adding, deleting and reordering gates renumbers them so they stay
in course order; other names are kept, and a new gate gets one derived from the gate it
follows (:func:`derived_gate_name`: "Gate10" -> "Gate10b").
"""

from __future__ import annotations

import dataclasses
import math
import re
import string
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.geometry.frames import quat_from_euler_zyx
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.track.model import MAX_GATES, MAX_NAME_CHARS, Gate, StartPose, Track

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


_NUMBERED = re.compile(r"(.*?)(\d+)")  # a name that ends in a number: its prefix and digits
_DERIVED = re.compile(r"(.*[\d ])([b-y])")  # a derived name: "Gate10b", "Split b"


@dataclass(frozen=True)
class GateNumbering:
    """Gate names numbered by place: ``prefix`` then the number, counting from ``first`` in
    course order, zero-padded to ``width`` digits (0: not padded)."""

    prefix: str
    first: int
    width: int = 0

    def name(self, number: int) -> str:
        """The name of the gate numbered ``number``."""
        return f"{self.prefix}{str(number).zfill(self.width)}"

    def numbers(self, name: str | None) -> bool:
        """Whether ``name`` is one of this scheme's (its prefix, then a number)."""
        m = _NUMBERED.fullmatch(name) if name is not None else None
        return m is not None and m.group(1) == self.prefix


def gate_numbering(track: Track) -> GateNumbering | None:
    """How ``track``'s gates are numbered by place, if they are: every name that ends in a
    number has the same prefix, and those names count 0 or 1, 2, 3, ... in course order (with
    the same zero-padding); gates with other names ("End") or none are skipped. At least two
    such names (or a one-gate track). None for names that are not such a scheme ("Gate10",
    "Gate3" in any other order; custom names)."""
    found = [m for g in track.gates
             if g.name is not None and (m := _NUMBERED.fullmatch(g.name)) is not None]
    if not found or (len(found) < 2 and len(track.gates) > 1):
        return None
    prefix, digits = found[0].group(1), found[0].group(2)
    first = int(digits)
    if first not in (0, 1):
        return None
    width = len(digits) if len(digits) > 1 and digits.startswith("0") else 0
    scheme = GateNumbering(prefix, first, width)
    if any(m.string != scheme.name(first + k) for k, m in enumerate(found)):
        return None
    return scheme


def renumbered(gates: Sequence[Gate], numbering: GateNumbering | None) -> list[Gate]:
    """``gates`` with the names of ``numbering`` renumbered in their order (the others kept);
    unchanged for None."""
    if numbering is None:
        return list(gates)
    out, number = [], numbering.first
    for g in gates:
        if numbering.numbers(g.name):
            name = numbering.name(number)
            number += 1
            if name != g.name:
                g = dataclasses.replace(g, name=name)
        out.append(g)
    return out


def derived_gate_name(base: str, taken: Iterable[str | None]) -> str:
    """A name for a gate added after the gate named ``base``, none of ``taken``: "Gate10" ->
    "Gate10b" (then "Gate10c", ...), "Split" -> "Split b", "Gate10b" -> "Gate10c"; when the
    letters run out, "Gate10 (2)", ...; at most ``MAX_NAME_CHARS`` characters."""
    used = {t for t in taken if t is not None}
    letters = string.ascii_lowercase
    m = _DERIVED.fullmatch(base)
    if m is not None:
        root, sep, rest = m.group(1), "", letters[letters.index(m.group(2)) + 1:]
    else:
        root, sep, rest = base, ("" if base[-1:].isdigit() else " "), letters[1:]
    candidates = [(root, sep + c) for c in rest] + [(base, f" ({k})")
                                                    for k in range(2, len(used) + 3)]
    for head, tail in candidates:
        name = head[:MAX_NAME_CHARS - len(tail)] + tail
        if name not in used:
            return name
    raise AssertionError("unreachable: more candidates than taken names")


def new_gate_name(track: Track, i: int) -> str | None:
    """The name of a gate added after gate ``i`` of a track whose names are not numbered by
    place: derived from gate ``i``'s (:func:`derived_gate_name`); None if gate ``i`` has none
    (it is labelled by its place, as its neighbour)."""
    base = track.gates[i].name
    if base is None:
        return None
    return derived_gate_name(base, (g.name for g in track.gates))


def add_gate_after(track: Track, i: int) -> Track:
    """A new gate after gate ``i``: half-way to the next gate (the first one on a closed
    track), facing from gate ``i`` to it, level; after the last gate of an open track,
    ``NEW_GATE_SPACING_M`` ahead along gate ``i``'s axis with its orientation. The size is
    gate ``i``'s. Names numbered by place are renumbered (G1..G15, a gate added after G8: the
    new one is G9, the later ones G10..G16); otherwise the new gate's name is derived from
    gate ``i``'s (:func:`new_gate_name`)."""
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
    numbering = gate_numbering(track)
    name = numbering.name(numbering.first) if numbering is not None else new_gate_name(track, i)
    new = Gate(position=_vec3(position),
               quaternion_wxyz=_quat(wxyz), width_m=g.width_m,
               height_m=g.height_m, name=name, border_m=g.border_m,
               shape=g.shape, radius_m=g.radius_m)
    gates = list(track.gates)
    gates.insert(i + 1, new)
    return _with_gates(track, renumbered(gates, numbering))


def delete_gate(track: Track, i: int) -> Track:
    """``track`` without gate ``i`` (a track keeps at least one gate); names numbered by place
    are renumbered."""
    _check_index(track, i)
    if len(track.gates) == 1:
        raise InvalidTrackError("gates", "cannot delete the only gate")
    gates = list(track.gates)
    del gates[i]
    return _with_gates(track, renumbered(gates, gate_numbering(track)))


def move_gate_in_order(track: Track, i: int, delta: int) -> Track:
    """Gate ``i`` moved ``delta`` places in the course order (-1: earlier, +1: later); names
    numbered by place are renumbered, so they stay in course order."""
    _check_index(track, i)
    j = i + delta
    if not 0 <= j < len(track.gates):
        raise InvalidTrackError("gates", f"gate {i} cannot move to place {j}")
    gates = list(track.gates)
    gates.insert(j, gates.pop(i))
    return _with_gates(track, renumbered(gates, gate_numbering(track)))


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
