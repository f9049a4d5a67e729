"""Warnings about valid tracks (a gate's frame reaching into the ground, an obstacle into an
opening) and the layout mistakes the readers refuse (a gate outside the arena or blocked)."""

from __future__ import annotations

import math
from typing import Any

import pytest

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.geometry.frames import quat_from_euler_zyx
from trackdesigner.core.track.checks import (
    check_layout,
    frame_bottom_z,
    ground_warnings,
    obstacle_warnings,
)
from trackdesigner.core.track.model import Arena, Box, Gate, Obstacle, Pole, Track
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
        "the frame of gate 1 reaches 0.30 m into the ground",)


def test_unnamed_gates_are_named_by_index_and_spheres_have_no_frame() -> None:
    track = Track("t", (Gate((0.0, 0.0, 0.1), shape="sphere", radius_m=1.0),
                        Gate((5.0, 0.0, 0.0)), Gate((9.0, 0.0, 0.849)), Gate((9.0, 0.0, 2.0))))
    assert frame_bottom_z(track.gates[0]) is None
    assert ground_warnings(track) == ("the frame of gate 2 reaches 0.85 m into the ground",
                                      "the frame of gate 3 reaches 1.0 mm into the ground")


# --- check_layout: mistakes refused on reading (issue 23) ------------------------------------

def _boxed(*gates: Gate, upper_z: float = 5.0, **kw: Any) -> Track:
    return Track("t", gates, arena=Arena((-10.0, -10.0, 0.0), (10.0, 10.0, upper_z)), **kw)


def test_a_gate_above_the_ceiling_is_refused_naming_it_and_the_bound() -> None:
    track = _boxed(Gate((0.0, 0.0, 1.0), name="G1"), Gate((3.0, 0.0, 3.0), name="G2"),
                   upper_z=2.5)
    with pytest.raises(InvalidTrackError) as info:
        check_layout(track)
    assert info.value.path == "gates[1].position[2]"
    assert info.value.reason == (
        "the centre of G2 (gate 2) is at z = 3.00 m, above the arena's ceiling (arena.upper[2] "
        "= 2.50 m): a flight through it leaves the arena; lower G2 to at most 2.00 m or raise "
        "the arena's ceiling to at least 3.50 m")


def test_a_gate_below_the_floor_or_beyond_a_wall_is_refused_with_the_way_back() -> None:
    floor = Track("t", (Gate((0.0, 0.0, 0.5)),), arena=Arena((-5, -5, 1.0), (5, 5, 4)))
    with pytest.raises(InvalidTrackError, match=r"below the arena's floor \(arena.lower\[2\] = "
                                                r"1.00 m\).*raise gate 1 to at least 1.50 m"):
        check_layout(floor)
    wall = Track("t", (Gate((6.0, 0.0, 1.0), name="W"),), arena=Arena((-5, -5, 0), (5, 5, 4)))
    with pytest.raises(InvalidTrackError, match=r"x = 5.00 m \(arena.upper\[0\]\): .*move W "
                                                r"to x <= 4.50 m or move that wall out to at "
                                                r"least 6.50 m") as info:
        check_layout(wall)
    assert info.value.path == "gates[0].position[0]"
    check_layout(_boxed(Gate((9.9, 0.0, 4.9))))  # inside, however close: the planner's concern


@pytest.mark.parametrize("obstacle,words", [
    (Pole((3.0, 0.0, 5.0), 0.3), "inside the pole obstacles[0] (at x 3.00, y 0.00 m, radius "
                                 "0.30 m, top 5.00 m)"),
    (Pole((3.0, 0.33, 5.0), 0.3), "0.03 m from the pole obstacles[0]"),
    (Box((3.0, 0.0, 2.0), (0.5, 0.5, 0.5)), "inside the box obstacles[0] (centre 3.00, 0.00, "
                                            "2.00 m, size 0.50 x 0.50 x 0.50 m)"),
])
def test_a_gate_an_obstacle_blocks_is_refused_naming_both(obstacle: Obstacle, words: str) -> None:
    track = Track("t", (Gate((0.0, 0.0, 1.0)), Gate((3.0, 0.0, 2.0), name="G2")),
                  obstacles=(obstacle,))
    with pytest.raises(InvalidTrackError) as info:
        check_layout(track)
    assert info.value.path == "gates[1].position"
    assert info.value.reason.startswith("G2 (gate 2) is blocked: its opening's centre is ")
    assert words in info.value.reason and "move the gate or the obstacle" in info.value.reason


def test_an_obstacle_in_the_edge_of_an_opening_is_a_warning_not_an_error() -> None:
    # A 1.5 m opening facing +x at (3, 0, 2): a pole 0.6 m to its side reaches into it.
    track = Track("t", (Gate((3.0, 0.0, 2.0), name="G1"),),
                  obstacles=(Pole((3.0, 0.6, 5.0), 0.2), Pole((3.0, 3.0, 5.0), 0.2)))
    check_layout(track)
    assert obstacle_warnings(track) == (
        "the pole obstacles[0] (at x 3.00, y 0.60 m, radius 0.20 m, top 5.00 m) reaches into "
        "the opening of G1 (gate 1)",)
    assert obstacle_warnings(default_track()) == ()
