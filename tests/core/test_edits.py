"""The panel's track edits: pure Track -> Track functions that validate like the format."""

from __future__ import annotations

import numpy as np
import pytest

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.track import edits
from trackdesigner.core.track.model import Gate, Track
from trackdesigner.io.builtin import default_track


def open_track(n: int = 3) -> Track:
    gates = tuple(Gate(position=(10.0 * i, 0.0, 2.0), name=f"g{i}") for i in range(n))
    return Track(name="line", gates=gates)


def test_add_after_a_middle_gate_goes_half_way_and_faces_the_next() -> None:
    t = default_track()
    new = edits.add_gate_after(t, 3)
    assert len(new.gates) == len(t.gates) + 1
    g = new.gates[4]
    a, b = np.array(t.gates[3].position), np.array(t.gates[4].position)
    np.testing.assert_allclose(g.position, (a + b) / 2, atol=1e-12)
    d = (b - a)[:2] / np.linalg.norm((b - a)[:2])
    np.testing.assert_allclose(g.axis[:2], d, atol=1e-9)
    assert abs(g.axis[2]) < 1e-12  # level
    assert g.name not in {x.name for x in t.gates}
    assert new.gates[:4] == t.gates[:4] and new.gates[5:] == t.gates[4:]


def test_add_after_the_last_gate_of_an_open_track_goes_ahead_along_its_axis() -> None:
    t = open_track()
    new = edits.add_gate_after(t, 2)
    np.testing.assert_allclose(new.gates[3].position,
                               (20.0 + edits.NEW_GATE_SPACING_M, 0.0, 2.0), atol=1e-12)


def test_add_after_the_last_gate_of_a_closed_track_goes_towards_the_first() -> None:
    t = default_track()
    new = edits.add_gate_after(t, len(t.gates) - 1)
    a, b = np.array(t.gates[-1].position), np.array(t.gates[0].position)
    np.testing.assert_allclose(new.gates[-1].position, (a + b) / 2, atol=1e-12)


def test_delete_and_reorder() -> None:
    t = open_track(4)
    assert [g.name for g in edits.delete_gate(t, 1).gates] == ["g0", "g2", "g3"]
    assert [g.name for g in edits.move_gate_in_order(t, 1, 1).gates] == ["g0", "g2", "g1", "g3"]
    assert [g.name for g in edits.move_gate_in_order(t, 1, -1).gates] == ["g1", "g0", "g2", "g3"]
    with pytest.raises(InvalidTrackError, match="cannot move"):
        edits.move_gate_in_order(t, 0, -1)
    with pytest.raises(InvalidTrackError, match="only gate"):
        edits.delete_gate(open_track(1), 0)
    with pytest.raises(InvalidTrackError, match="no gate 7"):
        edits.delete_gate(t, 7)


def test_set_gate_numeric_fields_round_trip_in_degrees() -> None:
    t = open_track()
    new = edits.set_gate(t, 1, position=(1.0, 2.0, 3.0), yaw_pitch_roll_deg=(30.0, -20.0, 5.0),
                         width_m=2.5, height_m=1.0, name="big")
    g = new.gates[1]
    assert g.position == (1.0, 2.0, 3.0) and g.width_m == 2.5 and g.height_m == 1.0
    np.testing.assert_allclose(g.yaw_pitch_roll_deg, (30.0, -20.0, 5.0), atol=1e-9)
    assert g.name == "big"
    assert t.gates[1].position == (10.0, 0.0, 2.0)  # the input is unchanged


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"width_m": 0.0}, "width"), ({"height_m": -1.0}, "height"),
    ({"position": (float("nan"), 0.0, 0.0)}, "position"), ({"name": ""}, "name")])
def test_set_gate_refuses_bad_values_by_name(kwargs: dict, field: str) -> None:
    with pytest.raises(InvalidTrackError) as info:
        edits.set_gate(open_track(), 0, **kwargs)
    assert info.value.path.split("[")[0] == field


def test_rename_track_validates_the_name() -> None:
    assert edits.rename_track(open_track(), "new").name == "new"
    with pytest.raises(InvalidTrackError):
        edits.rename_track(open_track(), "")


def test_set_course_and_start() -> None:
    t = open_track()
    loop = edits.set_course(t, closed=True, laps=3)
    assert loop.closed and loop.laps == 3 and loop.gates == t.gates
    with pytest.raises(InvalidTrackError) as info:
        edits.set_course(t, closed=False, laps=2)
    assert info.value.path == "laps"
    started = edits.set_start(t, (1.0, -2.0, 0.0), 0.5)
    assert started.start is not None and started.start.position == (1.0, -2.0, 0.0)
    assert started.start.yaw_rad == pytest.approx(0.5)
    assert edits.set_start(started, None).start is None
