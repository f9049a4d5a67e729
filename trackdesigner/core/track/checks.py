"""Checks that warn about a valid track rather than refuse it, in words for the user.

Frames and units: world z-up, the ground at z = 0, metres. A gate's frame is its outer
rectangle (the opening plus ``border_m`` on every side) in the gate's y-z plane, turned by
the gate's orientation; a sphere gate has no frame.
"""

from __future__ import annotations

from trackdesigner.core.track.model import Gate, Track

GROUND_TOLERANCE_M = 1e-6  # a frame reaching less than this into the ground only touches it


def vertical_reach_m(gate: Gate, grow_m: float = 0.0) -> float:
    """How far (m) ``gate``'s opening, grown by ``grow_m`` on every side, reaches above and
    below its centre along world z, with its pitch and roll (a turn about world z leaves it
    unchanged); for a sphere gate, its radius plus ``grow_m``."""
    if gate.is_sphere:
        return float(gate.radius_m or 0.0) + grow_m
    rot = gate.rotation
    return float(abs(rot[2, 1]) * (0.5 * gate.width_m + grow_m)
                 + abs(rot[2, 2]) * (0.5 * gate.height_m + grow_m))


def frame_bottom_z(gate: Gate) -> float | None:
    """The height (m, world z) of the lowest point of ``gate``'s frame's outer edge, with its
    pitch and roll; None for a sphere gate (no frame)."""
    if gate.is_sphere:
        return None
    return gate.position[2] - vertical_reach_m(gate, gate.border_m)


def _length(x: float) -> str:
    """A length for people: centimetres and up in metres, smaller in millimetres."""
    return f"{x:.2f} m" if x >= 0.005 else f"{x * 1e3:.1f} mm"


def ground_warnings(track: Track) -> tuple[str, ...]:
    """One warning per gate whose frame reaches below the ground, in course order, naming the
    gate (its name, else "gate <index>", 0-based as in crash details) and by how much: "the
    frame of G3 reaches 0.12 m into the ground". Empty when every frame is clear."""
    out = []
    for i, gate in enumerate(track.gates):
        bottom = frame_bottom_z(gate)
        if bottom is not None and bottom < -GROUND_TOLERANCE_M:
            label = gate.name if gate.name is not None else f"gate {i}"
            out.append(f"the frame of {label} reaches {_length(-bottom)} into the ground")
    return tuple(out)
