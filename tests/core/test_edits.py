"""The panel's track edits: pure Track -> Track functions that validate like the format."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.track import edits
from trackdesigner.core.track.model import MAX_NAME_CHARS, Gate, Track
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
    assert new.gates[:4] == t.gates[:4]
    assert [x.position for x in new.gates[5:]] == [x.position for x in t.gates[4:]]
    assert [x.name for x in new.gates] == [f"G{k}" for k in range(1, 17)]  # by place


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


def named_track(names: list[str | None]) -> Track:
    gates = tuple(Gate(position=(10.0 * i, 0.0, 2.0), name=name) for i, name in enumerate(names))
    return Track(name="named", gates=gates)


def test_delete_and_reorder() -> None:
    t = named_track(["a", "b", "c", "d"])  # not numbered by place: the names are kept
    assert [g.name for g in edits.delete_gate(t, 1).gates] == ["a", "c", "d"]
    assert [g.name for g in edits.move_gate_in_order(t, 1, 1).gates] == ["a", "c", "b", "d"]
    assert [g.name for g in edits.move_gate_in_order(t, 1, -1).gates] == ["b", "a", "c", "d"]
    t = open_track(4)
    with pytest.raises(InvalidTrackError, match="cannot move"):
        edits.move_gate_in_order(t, 0, -1)
    with pytest.raises(InvalidTrackError, match="only gate"):
        edits.delete_gate(open_track(1), 0)
    with pytest.raises(InvalidTrackError, match="no gate 7"):
        edits.delete_gate(t, 7)


def names(track: Track) -> list[str | None]:
    return [g.name for g in track.gates]


def test_a_gate_added_after_g8_is_g9_and_the_later_ones_shift() -> None:
    t = default_track()
    assert names(t) == [f"G{k}" for k in range(1, 16)]
    new = edits.add_gate_after(t, 7)  # after G8
    assert names(new) == [f"G{k}" for k in range(1, 17)]
    np.testing.assert_allclose(new.gates[8].position,
                               (np.array(t.gates[7].position) + t.gates[8].position) / 2)
    assert new.gates[9].position == t.gates[8].position  # the old G9 is now G10


def test_deleting_and_reordering_keep_the_numbering_by_place() -> None:
    t = default_track()
    deleted = edits.delete_gate(t, 2)  # G3
    assert names(deleted) == [f"G{k}" for k in range(1, 15)]
    assert deleted.gates[2].position == t.gates[3].position
    moved = edits.move_gate_in_order(t, 3, 1)  # G4 one later
    assert names(moved) == names(t)
    assert moved.gates[3].position == t.gates[4].position
    assert moved.gates[4].position == t.gates[3].position


@pytest.mark.parametrize(("before", "i", "after"), [
    (["g0", "g1", "g2"], 0, ["g0", "g1", "g2", "g3"]),  # counting from 0
    (["G01", "G02", "G03"], 1, ["G01", "G02", "G03", "G04"]),  # zero-padded
    (["G1", "G2", "End"], 0, ["G1", "G2", "G3", "End"]),  # other names skipped
    (["Gate 1", None, "Gate 2"], 1, ["Gate 1", None, "Gate 2", "Gate 3"]),
    (["G1"], 0, ["G1", "G2"]),
])
def test_names_numbered_by_place_are_renumbered(before: list[str | None], i: int,
                                                 after: list[str | None]) -> None:
    assert names(edits.add_gate_after(named_track(before), i)) == after


@pytest.mark.parametrize(("before", "i", "after"), [
    (["Gate10", "Gate21", "Gate2"], 0, ["Gate10", "Gate10b", "Gate21", "Gate2"]),  # FG ids
    (["Gate10", "Gate10b", "Gate2"], 0, ["Gate10", "Gate10c", "Gate10b", "Gate2"]),
    (["Gate10", "Gate10b", "Gate2"], 1, ["Gate10", "Gate10b", "Gate10c", "Gate2"]),
    (["Split", "Dive"], 0, ["Split", "Split b", "Dive"]),
    (["G2", "G3", "G4"], 2, ["G2", "G3", "G4", "G4b"]),  # not from 0 or 1
    (["L1G1", "L1G2", "L2G1"], 1, ["L1G1", "L1G2", "L1G2b", "L2G1"]),  # two prefixes
    (["G1", "End"], 1, ["G1", "End", "End b"]),  # one numbered name is no scheme
    ([None, None], 0, [None, None, None]),  # unnamed: labelled by place
])
def test_other_names_are_kept_and_a_new_one_is_derived(before: list[str | None], i: int,
                                                       after: list[str | None]) -> None:
    t = named_track(before)
    assert edits.gate_numbering(t) is None
    assert names(edits.add_gate_after(t, i)) == after
    assert names(edits.delete_gate(t, 0)) == before[1:]


def test_a_derived_name_stays_unique_and_within_the_length_limit() -> None:
    taken = ["Gate10"] + [f"Gate10{c}" for c in "bcdefghijklmnopqrstuvwxyz"]
    assert edits.derived_gate_name("Gate10", taken) == "Gate10 (2)"
    long = edits.derived_gate_name("x" * MAX_NAME_CHARS, ["x" * MAX_NAME_CHARS])
    assert len(long) == MAX_NAME_CHARS and long.endswith(" b")


def test_the_published_tracks_numbered_by_place() -> None:
    from trackdesigner.io.files import load_track

    data = Path(__file__).resolve().parents[2] / "trackdesigner" / "data" / "tracks"
    numbered = {p.stem for p in data.glob("*.json")
                if edits.gate_numbering(load_track(p)) is not None}
    assert numbered == {"bit_fast_fly_n7_loop", "lsy_drone_racing_2025_26",
                        "lsy_drone_racing_2025_summer", "uzh_multistory_arena_penicka",
                        "uzh_split_s_togt_gates"}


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
