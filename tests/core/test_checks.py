"""Warnings about valid tracks: a gate's frame reaching into the ground."""

from __future__ import annotations

import math
from typing import Any

import pytest

from trackdesigner.core.geometry.frames import quat_from_euler_zyx
from trackdesigner.core.track.checks import frame_bottom_z, ground_warnings
from trackdesigner.core.track.model import Gate, Track
from trackdesigner.io.builtin import default_track


def turned(z: float, pitch_deg: float = 0.0, roll_deg: float = 0.0, **kw: Any) -> Gate:
    q = quat_from_euler_zyx(0.3, math.radians(pitch_deg), math.radians(roll_deg))
    return Gate((1.0, 2.0, z), tuple(float(x) for x in q), **kw)  # type: ignore[arg-type]


def test_a_level_frame_reaching_into_the_ground_is_warned_of_by_how_much() -> None:
    low = Gate((0.0, 0.0, 0.73), height_m=1.5, name="G3")  # 0.73 - 0.75 - 0.1 = -0.12
    assert frame_bottom_z(low) == pytest.approx(-0.12)
    track = Track("t", (Gate((0.0, 0.0, 2.0), name="G1"), low))
    assert ground_warnings(track) == ("the frame of G3 reaches 0.12 m into the ground",)


def test_a_frame_clear_of_or_touching_the_ground_is_no_warning() -> None:
    assert ground_warnings(default_track()) == ()
    touching = Gate((0.0, 0.0, 0.85), height_m=1.5)  # 0.85 - 0.75 - 0.1 = 0
    assert ground_warnings(Track("t", (touching,))) == ()


def test_the_frame_is_turned_by_its_pitch_and_roll() -> None:
    kw: dict[str, Any] = {"width_m": 3.0, "height_m": 1.0, "name": "wide"}
    assert ground_warnings(Track("t", (turned(1.0, **kw),))) == ()  # 1 - 0.5 - 0.1 = 0.4
    rolled = turned(1.0, roll_deg=90.0, **kw)  # the width is vertical: 1 - 1.5 - 0.1
    assert frame_bottom_z(rolled) == pytest.approx(-0.6)
    assert ground_warnings(Track("t", (rolled,))) == (
        "the frame of wide reaches 0.60 m into the ground",)
    tall: dict[str, Any] = {"width_m": 1.0, "height_m": 3.0}
    pitched = turned(1.0, pitch_deg=90.0, **tall)  # lying flat: the frame is level
    assert frame_bottom_z(pitched) == pytest.approx(1.0)
    tilted = turned(1.0, pitch_deg=60.0, **tall)  # half the height's extent remains vertical
    assert frame_bottom_z(tilted) == pytest.approx(1.0 - 0.5 * 1.6)
    assert ground_warnings(Track("t", (turned(0.5, pitch_deg=60.0, **tall),))) == (
        "the frame of gate 0 reaches 0.30 m into the ground",)


def test_unnamed_gates_are_named_by_index_and_spheres_have_no_frame() -> None:
    track = Track("t", (Gate((0.0, 0.0, 0.1), shape="sphere", radius_m=1.0),
                        Gate((5.0, 0.0, 0.0)), Gate((9.0, 0.0, 0.849)), Gate((9.0, 0.0, 2.0))))
    assert frame_bottom_z(track.gates[0]) is None
    assert ground_warnings(track) == ("the frame of gate 1 reaches 0.85 m into the ground",
                                      "the frame of gate 2 reaches 1.0 mm into the ground")
