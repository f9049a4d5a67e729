"""Track model invariants (the file-level validation is in tests/formats)."""

from __future__ import annotations

import pytest

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.track.model import MAX_GATES, Gate, Track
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
