"""Track model invariants (the file-level validation is in tests/formats)."""

from __future__ import annotations

import pytest

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.track.model import MAX_GATES, MAX_OBSTACLES, Arena, Box, Gate, Pole, Track
from trackdesigner.io.builtin import default_track


def test_passages_repeat_the_gates_for_each_lap() -> None:
    g = (Gate((0.0, 0.0, 1.0)), Gate((5.0, 0.0, 1.0)), Gate((5.0, 5.0, 1.0)))
    track = Track("t", g, closed=True, laps=3)
    assert track.passages == (0, 1, 2) * 3
    assert track.waypoint_positions().shape == (9, 3)


@pytest.mark.parametrize("kwargs,path", [
    ({"name": ""}, "name"), ({"name": "x" * 201}, "name"), ({"gates": ()}, "gates"),
    ({"laps": 0}, "laps"), ({"laps": 101, "closed": True}, "laps"), ({"laps": 2}, "laps"),
    ({"laps": True}, "laps"), ({"closed": 1}, "closed"),
    ({"gates": (Gate((0.0, 0.0, 0.0)),) * (MAX_GATES + 1)}, "gates"),
])
def test_invalid_tracks_name_the_field(kwargs: dict, path: str) -> None:
    base = {"name": "t", "gates": (Gate((0.0, 0.0, 1.0)),)}
    base.update(kwargs)
    with pytest.raises(InvalidTrackError) as info:
        Track(**base)
    assert info.value.path == path


@pytest.mark.parametrize("kwargs,path", [
    ({"position": (float("nan"), 0.0, 0.0)}, "position[0]"),
    ({"position": (10**400, 0.0, 0.0)}, "position[0]"),
    ({"position": (1e300, 0.0, 0.0)}, "position[0]"),
    ({"position": (True, 0.0, 0.0)}, "position[0]"),
    ({"position": (0.0, 0.0)}, "position"),
    ({"quaternion_wxyz": (0.0, 0.0, 0.0, 0.0)}, "quaternion"),
    ({"width_m": 0.0}, "width"), ({"height_m": -1.0}, "height"),
    ({"border_m": 0.0}, "border"), ({"border_m": 101.0}, "border"),
    ({"border_m": "0.1"}, "border"), ({"shape": "circle"}, "shape"),
    ({"shape": "sphere"}, "radius"), ({"shape": "sphere", "radius_m": 0.0}, "radius"),
    ({"radius_m": 0.3}, "radius"),
])
def test_invalid_gates_name_the_field(kwargs: dict, path: str) -> None:
    base = {"position": (0.0, 0.0, 1.0)}
    base.update(kwargs)
    with pytest.raises(InvalidTrackError) as info:
        Gate(**base)
    assert info.value.path == path


def test_builtin_track_matches_its_description() -> None:
    import numpy as np

    track = default_track()
    assert len(track.gates) == 15 and track.closed
    pts = track.gate_centres
    gaps = np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1)
    assert gaps.min() >= 6.0 and gaps.max() <= 30.0
    pitches = [abs(g.yaw_pitch_roll_deg[1]) for g in track.gates]
    assert max(pitches) >= 30.0
    yaws = [g.yaw_pitch_roll_deg[0] for g in track.gates]
    assert np.ptp(yaws) > 270.0 and np.ptp(pts[:, 2]) > 3.0


def test_new_gate_fields_defaults_and_sphere() -> None:
    g = Gate((0.0, 0.0, 1.0))
    assert (g.border_m, g.shape, g.radius_m, g.is_sphere) == (0.1, "rectangle", None, False)
    w = Gate((0.0, 0.0, 1.0), shape="sphere", radius_m=0.3)
    assert w.is_sphere and w.radius_m == 0.3
    track = Track("t", (g, Gate((1.0, 0.0, 1.0), border_m=0.2)))
    assert track.gate_borders.tolist() == [0.1, 0.2]
    assert track.obstacles == () and track.arena is None


def test_obstacles_and_arena() -> None:
    pole, box = Pole((1.0, 2.0, 3.0), 0.1), Box((0.0, 0.0, 1.0), (1.0, 2.0, 3.0), 0.5)
    track = Track("t", (Gate((0.0, 0.0, 1.0)),), obstacles=[pole, box],
                  arena=Arena((-5.0, -5.0, 0.0), (5.0, 5.0, 4.0)))
    assert track.obstacles == (pole, box) and box.yaw_rad == 0.5
    assert track.arena is not None and track.arena.upper == (5.0, 5.0, 4.0)


@pytest.mark.parametrize("make,path", [
    (lambda: Pole((0.0, 0.0, 0.0), 0.1), "position[2]"),
    (lambda: Pole((0.0, 0.0, 1.0), 0.0), "radius"),
    (lambda: Pole((0.0, 0.0), 0.1), "position"),
    (lambda: Box((0.0, 0.0, 1.0), (1.0, 0.0, 1.0)), "size[1]"),
    (lambda: Box((0.0, 0.0, float("inf")), (1.0, 1.0, 1.0)), "position[2]"),
    (lambda: Box((0.0, 0.0, 1.0), (1.0, 1.0, 1.0), 1e9), "yaw_deg"),
    (lambda: Arena((0.0, 0.0, 0.0), (1.0, 1.0, 0.0)), "upper[2]"),
    (lambda: Arena((0.0, 0.0, 0.0), (1.0, 1.0)), "upper"),
    (lambda: Track("t", (Gate((0.0, 0.0, 1.0)),), obstacles=(Gate((0.0, 0.0, 1.0)),)),
     "obstacles[0]"),
    (lambda: Track("t", (Gate((0.0, 0.0, 1.0)),),
                   obstacles=(Pole((0.0, 0.0, 1.0), 0.1),) * (MAX_OBSTACLES + 1)), "obstacles"),
    (lambda: Track("t", (Gate((0.0, 0.0, 1.0)),), arena=(0, 0)), "arena"),
])
def test_invalid_obstacles_and_arenas_name_the_field(make: object, path: str) -> None:
    with pytest.raises(InvalidTrackError) as info:
        make()  # type: ignore[operator]
    assert info.value.path == path


def test_a_new_gate_copies_the_frame_and_the_shape_of_its_neighbour() -> None:
    from trackdesigner.core.track.edits import add_gate_after

    track = Track("t", (Gate((0.0, 0.0, 1.0), border_m=0.16),
                        Gate((5.0, 0.0, 1.0), shape="sphere", radius_m=0.3)))
    added = add_gate_after(add_gate_after(track, 0), 2)
    assert added.gates[1].border_m == 0.16 and added.gates[1].shape == "rectangle"
    assert added.gates[3].shape == "sphere" and added.gates[3].radius_m == 0.3


@pytest.mark.parametrize("gate", [
    lambda: Gate((0.0, 0.0, -1.0), name="G3"),
    lambda: Gate((0.0, 0.0, -1.0), name="G3", shape="sphere", radius_m=0.3),
])
def test_a_gate_centre_below_the_ground_is_refused_naming_the_gate_and_the_value(
        gate: object) -> None:
    with pytest.raises(InvalidTrackError) as info:
        gate()  # type: ignore[operator]
    assert info.value.path == "position[2]"
    assert "G3" in info.value.reason and "below the ground" in info.value.reason
    assert "-1" in info.value.reason


def test_a_gate_centre_on_the_ground_is_accepted() -> None:
    assert Gate((0.0, 0.0, 0.0)).position[2] == 0.0
    with pytest.raises(InvalidTrackError, match=r"the gate is below the ground.*-0\.01"):
        Gate((0.0, 0.0, -0.01))  # unnamed


def test_edits_and_files_refuse_a_gate_below_the_ground() -> None:
    from trackdesigner.core.track import edits
    from trackdesigner.io.formats.track_json import track_from_dict

    t = default_track()
    with pytest.raises(InvalidTrackError) as info:
        edits.set_gate(t, 2, position=(0.0, 0.0, -1.0))
    assert info.value.path == "position[2]" and "G3" in info.value.reason
    doc = {"name": "t", "gates": [{"position": [0, 0, 2]},
                                  {"name": "G2", "position": [5, 0, -1]}]}
    with pytest.raises(InvalidTrackError) as info:
        track_from_dict(doc)
    assert info.value.path == "gates[1].position[2]"
    assert "G2" in str(info.value) and "got -1" in str(info.value)


def test_a_start_below_the_ground_is_refused_by_name() -> None:
    from trackdesigner.core.track.model import StartPose

    with pytest.raises(InvalidTrackError, match=r"position\[2\].*below the ground"):
        StartPose(position=(0.0, 0.0, -0.5))
    assert StartPose(position=(0.0, 0.0, 0.0)).position[2] == 0.0
