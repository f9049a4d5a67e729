"""trackdesigner/track@1: reading, writing, validation paths, round trips, JSON Schema."""

from __future__ import annotations

import copy
import json
import math
import time
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.geometry.frames import quat_from_euler_zyx, rotmat_from_quat
from trackdesigner.core.track.checks import check_layout
from trackdesigner.core.track.model import Arena, Box, Gate, Pole, StartPose, Track
from trackdesigner.io.files import track_schema
from trackdesigner.io.formats.track_json import (
    TRACK_FORMAT,
    euler_zyx_deg_from_quat,
    track_from_dict,
    track_from_json_text,
    track_to_dict,
    track_to_json_text,
)

DATA = Path(__file__).resolve().parents[1] / "data"
SCHEMA = jsonschema.Draft202012Validator(track_schema())


def base_doc() -> dict[str, Any]:
    return {
        "format": TRACK_FORMAT, "name": "T", "closed": True, "laps": 2,
        "start": {"position": [0.0, 0.0, 1.0], "yaw_deg": 10.0},
        "gates": [
            {"name": "G1", "position": [1.0, 2.0, 3.0], "yaw_deg": 10.0, "pitch_deg": 5.0,
             "roll_deg": 1.0, "width": 1.0, "height": 2.0},
            {"position": [4.0, 5.0, 6.0], "quaternion": [1.0, 0.0, 0.0, 0.0]},
            {"position": [7.0, 8.0, 9.0]},
            {"position": [1.0, 1.0, 1.0]},
        ],
    }


def assert_tracks_close(a: Track, b: Track, tol: float = 1e-9) -> None:
    assert (a.name, a.closed, a.laps, len(a.gates)) == (b.name, b.closed, b.laps, len(b.gates))
    for ga, gb in zip(a.gates, b.gates, strict=True):
        assert ga.name == gb.name
        assert ga.position == gb.position
        assert (ga.width_m, ga.height_m) == (gb.width_m, gb.height_m)
        np.testing.assert_allclose(ga.rotation, gb.rotation, atol=tol, rtol=0)
    assert (a.start is None) == (b.start is None)
    if a.start is not None and b.start is not None:
        assert a.start.position == b.start.position
        assert a.start.yaw_rad == pytest.approx(b.start.yaw_rad, abs=1e-12)


def test_valid_document_and_defaults() -> None:
    t = track_from_dict(base_doc())
    assert (t.name, t.closed, t.laps, len(t.passages)) == ("T", True, 2, 8)
    assert t.start is not None and t.start.yaw_rad == pytest.approx(math.radians(10.0))
    g0, g1, g2 = t.gates[:3]
    assert (g0.width_m, g0.height_m, g0.name) == (1.0, 2.0, "G1")
    np.testing.assert_allclose(g0.quaternion_wxyz, quat_from_euler_zyx(
        *np.radians([10.0, 5.0, 1.0])), atol=1e-15)
    assert g1.quaternion_wxyz == (1.0, 0.0, 0.0, 0.0) and g1.name is None
    assert (g2.width_m, g2.height_m) == (1.5, 1.5)
    minimal = track_from_dict({"name": "m", "gates": [{"position": [0, 0, 1]}]})
    assert (minimal.closed, minimal.laps, minimal.start) == (False, 1, None)


def test_quaternion_is_normalised_and_matches_euler() -> None:
    q = quat_from_euler_zyx(0.3, -0.2, 0.1)
    doc = {"name": "q", "gates": [{"position": [0, 0, 1], "quaternion": list(5.0 * q)},
                                  {"position": [0, 0, 1], "yaw_deg": math.degrees(0.3),
                                   "pitch_deg": math.degrees(-0.2),
                                   "roll_deg": math.degrees(0.1)}]}
    a, b = track_from_dict(doc).gates
    np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-12)


def test_integral_float_laps_accepted_fractional_refused() -> None:
    doc = base_doc()
    doc["laps"] = 3.0
    assert track_from_dict(doc).laps == 3
    doc["laps"] = 2.5
    with pytest.raises(InvalidTrackError, match="laps"):
        track_from_dict(doc)


def test_output_shape() -> None:
    out = track_to_dict(track_from_dict(base_doc()))
    assert out["format"] == TRACK_FORMAT
    assert list(out) == ["format", "name", "closed", "laps", "start", "gates"]
    assert set(out["gates"][0]) == {"name", "position", "yaw_deg", "pitch_deg", "roll_deg",
                                    "width", "height"}
    assert "name" not in out["gates"][1] and "quaternion" not in out["gates"][1]
    assert out["gates"][0]["yaw_deg"] == pytest.approx(10.0)
    assert out["start"] == {"position": [0.0, 0.0, 1.0], "yaw_deg": pytest.approx(10.0)}
    assert "start" not in track_to_dict(Track("x", (Gate((0.0, 0.0, 1.0)),)))
    json.dumps(out, allow_nan=False)


@pytest.mark.parametrize("name", ["five-gate-loop", "flightgoggles-hard", "lsy-2025"])
def test_samples_load_and_round_trip(name: str) -> None:
    text = (DATA / f"{name}.json").read_text()
    track = track_from_json_text(text)
    assert track.name == name
    SCHEMA.validate(json.loads(text))
    assert_tracks_close(track, track_from_json_text(track_to_json_text(track)))


@pytest.mark.parametrize("pitch_deg", [90.0, -90.0, 89.9999999, 45.0])
def test_round_trip_precise_at_gimbal_lock(pitch_deg: float) -> None:
    q = quat_from_euler_zyx(0.7, math.radians(pitch_deg), -1.1)
    gate = Gate((0.0, 0.0, 1.0), tuple(q))  # type: ignore[arg-type]
    back = track_from_dict(track_to_dict(Track("g", (gate,)))).gates[0]
    np.testing.assert_allclose(back.rotation, gate.rotation, atol=1e-13, rtol=0)
    yaw, pitch, roll = euler_zyx_deg_from_quat(q)
    np.testing.assert_allclose(rotmat_from_quat(quat_from_euler_zyx(
        *np.radians([yaw, pitch, roll]))), rotmat_from_quat(q), atol=1e-13)


def _set(path: str, value: object) -> Callable[[dict[str, Any]], None]:
    """A mutation setting the dotted/indexed ``path`` of the document to ``value``."""
    def mutate(doc: dict[str, Any]) -> None:
        keys = [int(k) if k.isdigit() else k for k in path.replace("[", ".").replace("]", "")
                .split(".")]
        target: Any = doc
        for k in keys[:-1]:
            target = target[k]
        target[keys[-1]] = value
    return mutate


def _delete(path: str) -> Callable[[dict[str, Any]], None]:
    def mutate(doc: dict[str, Any]) -> None:
        head, _, last = path.rpartition(".")
        target: Any = doc
        for k in [int(k) if k.isdigit() else k for k in head.replace("[", ".")
                  .replace("]", "").split(".") if k]:
            target = target[k]
        del target[last]
    return mutate


# (id, mutation, expected path substring, expressible in JSON Schema)
BAD_CASES: list[tuple[str, Callable[[dict[str, Any]], None], str, bool]] = [
    ("unknown top key", _set("colour", "red"), "colour", True),
    ("unknown gate key", _set("gates[0].colour", "red"), "gates[0].colour", True),
    ("unknown start key", _set("start.velocity", [0, 0, 0]), "start.velocity", True),
    ("missing name", _delete("name"), "name", True),
    ("missing gates", _delete("gates"), "gates", True),
    ("missing gate position", _delete("gates[2].position"), "gates[2].position", True),
    ("missing start position", _delete("start.position"), "start.position", True),
    ("nan coordinate", _set("gates[3].position[1]", float("nan")), "gates[3].position[1]",
     False),  # JSON has no NaN; jsonschema lets a Python NaN through
    ("inf coordinate", _set("gates[3].position[1]", float("inf")), "gates[3].position[1]", True),
    ("huge coordinate", _set("gates[3].position[1]", 1e6), "gates[3].position[1]", True),
    ("gate below the ground", _set("gates[3].position[2]", -1.0), "gates[3].position[2]", True),
    ("huge int", _set("gates[3].position[1]", 10**400), "gates[3].position[1]", True),
    ("bool coordinate", _set("gates[3].position[1]", True), "gates[3].position[1]", True),
    ("string coordinate", _set("gates[3].position[1]", "1.0"), "gates[3].position[1]", True),
    ("null coordinate", _set("gates[3].position[0]", None), "gates[3].position[0]", True),
    ("short position", _set("gates[0].position", [1.0, 2.0]), "gates[0].position", True),
    ("long position", _set("gates[0].position", [1, 2, 3, 4]), "gates[0].position", True),
    ("string position", _set("gates[0].position", "1,2,3"), "gates[0].position", True),
    ("object position", _set("gates[0].position", {"x": 1}), "gates[0].position", True),
    ("bool yaw", _set("gates[0].yaw_deg", True), "gates[0].yaw_deg", True),
    ("string yaw", _set("gates[0].yaw_deg", "90"), "gates[0].yaw_deg", True),
    ("huge yaw", _set("gates[0].yaw_deg", 1e9), "gates[0].yaw_deg", True),
    ("inf pitch", _set("gates[0].pitch_deg", float("-inf")), "gates[0].pitch_deg", True),
    ("null roll", _set("gates[0].roll_deg", None), "gates[0].roll_deg", True),
    ("zero quaternion", _set("gates[1].quaternion", [0, 0, 0, 0]), "gates[1].quaternion", False),
    ("short quaternion", _set("gates[1].quaternion", [1, 0, 0]), "gates[1].quaternion", True),
    ("string quaternion entry", _set("gates[1].quaternion", [1, "0", 0, 0]),
     "gates[1].quaternion[1]", True),
    ("quaternion and yaw", _set("gates[1].yaw_deg", 5.0), "gates[1].quaternion", True),
    ("quaternion and roll", _set("gates[1].roll_deg", 0.0), "gates[1].quaternion", True),
    ("zero width", _set("gates[0].width", 0.0), "gates[0].width", True),
    ("negative height", _set("gates[0].height", -1.0), "gates[0].height", True),
    ("huge height", _set("gates[0].height", 1000.0), "gates[0].height", True),
    ("bool width", _set("gates[2].width", True), "gates[2].width", True),
    ("string width", _set("gates[2].width", "1.5"), "gates[2].width", True),
    ("zero laps", _set("laps", 0), "laps", True),
    ("too many laps", _set("laps", 101), "laps", True),
    ("huge int laps", _set("laps", 10**400), "laps", True),
    ("fractional laps", _set("laps", 2.5), "laps", True),
    ("bool laps", _set("laps", True), "laps", True),
    ("string laps", _set("laps", "2"), "laps", True),
    ("laps on open track", _set("closed", False), "laps", True),
    ("string closed", _set("closed", "yes"), "closed", True),
    ("int closed", _set("closed", 1), "closed", True),
    ("empty name", _set("name", ""), "name", True),
    ("long name", _set("name", "x" * 201), "name", True),
    ("number name", _set("name", 5), "name", True),
    ("long gate name", _set("gates[0].name", "g" * 201), "gates[0].name", True),
    ("number gate name", _set("gates[0].name", 3), "gates[0].name", True),
    ("no gates", _set("gates", []), "gates", True),
    ("object gates", _set("gates", {"0": {"position": [0, 0, 1]}}), "gates", True),
    ("string gates", _set("gates", "abc"), "gates", True),
    ("too many gates", _set("gates", [{"position": [0, 0, 1]}] * 1001), "gates", True),
    ("gate not an object", _set("gates[2]", [7, 8, 9]), "gates[2]", True),
    ("wrong format", _set("format", "trackdesigner/track@2"), "format", True),
    ("number format", _set("format", 1), "format", True),
    ("start not an object", _set("start", [0, 0, 1]), "start", True),
    ("string start yaw", _set("start.yaw_deg", "north"), "start.yaw_deg", True),
    ("inf start position", _set("start.position[2]", float("inf")), "start.position[2]", True),
]


@pytest.mark.parametrize(("mutate", "path"), [(m, p) for _, m, p, _ in BAD_CASES],
                         ids=[c[0] for c in BAD_CASES])
def test_bad_documents_name_the_field(mutate: Callable[[dict[str, Any]], None],
                                      path: str) -> None:
    doc = base_doc()
    mutate(doc)
    with pytest.raises(InvalidTrackError) as info:
        track_from_dict(doc)
    assert info.value.path == path, str(info.value)
    assert isinstance(info.value, ValueError) and info.value.reason


@pytest.mark.parametrize("mutate", [m for _, m, _, s in BAD_CASES if s],
                         ids=[c[0] for c in BAD_CASES if c[3]])
def test_schema_rejects_bad_documents(mutate: Callable[[dict[str, Any]], None]) -> None:
    doc = base_doc()
    mutate(doc)
    assert not SCHEMA.is_valid(doc)


@pytest.mark.parametrize("doc", [[], "track", None, 3, True])
def test_non_object_documents(doc: object) -> None:
    with pytest.raises(InvalidTrackError, match="must be an object") as info:
        track_from_dict(doc)
    assert info.value.path == ""


def test_huge_gate_count_refused_before_conversion() -> None:
    doc = {"name": "big", "gates": [{"position": [0.0, 0.0, 1.0]}] * 200_000}
    t0 = time.perf_counter()
    with pytest.raises(InvalidTrackError, match="at most 1000") as info:
        track_from_dict(doc)
    assert time.perf_counter() - t0 < 0.5  # converting 200,000 gates would take seconds
    assert info.value.path == "gates"


@pytest.mark.parametrize(("text", "reason"), [
    ('{"name": "x", "gates": [', "not valid JSON"),
    ('{"name": "x", "name": "y", "gates": []}', "duplicate key"),
    ("[" * 100_000 + "]" * 100_000, "not valid JSON"),
    ('{"name": "x", "gates": [{"position": [' + "9" * 5000 + ", 0, 0]}]}", "not valid JSON"),
    ('{"name": "x", "gates": [{"position": [NaN, 0, 0]}]}', "finite"),
])
def test_json_text_errors(text: str, reason: str) -> None:
    with pytest.raises(InvalidTrackError, match=reason):
        track_from_json_text(text)


def test_schema_accepts_written_documents_and_samples() -> None:
    jsonschema.Draft202012Validator.check_schema(track_schema())
    SCHEMA.validate(base_doc())
    SCHEMA.validate(track_to_dict(track_from_dict(base_doc())))
    doc = base_doc()
    doc["laps"] = 3.0  # an integral float is an integer for JSON Schema, and for the reader
    SCHEMA.validate(doc)


# ---- property tests -------------------------------------------------------------------------

coords = st.floats(-1e5, 1e5, allow_nan=False)
heights = st.floats(0.0, 1e5, allow_nan=False)  # a gate's centre is not below the ground
names = st.text(min_size=1, max_size=30)
unit_quats = st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(
    lambda q: float(np.linalg.norm(q)) > 1e-3)
gates = st.builds(Gate, position=st.tuples(coords, coords, heights), quaternion_wxyz=unit_quats,
                  width_m=st.floats(1e-3, 100.0), height_m=st.floats(1e-3, 100.0),
                  name=st.none() | names)
starts = st.none() | st.builds(StartPose, position=st.tuples(coords, coords, heights),
                               yaw_rad=st.floats(-60.0, 60.0))


@st.composite
def tracks(draw: st.DrawFn) -> Track:
    closed = draw(st.booleans())
    laps = draw(st.integers(1, 100)) if closed else 1
    return Track(name=draw(names), gates=tuple(draw(st.lists(gates, min_size=1, max_size=8))),
                 closed=closed, laps=laps, start=draw(starts))


@settings(max_examples=150, deadline=None)
@given(tracks())
def test_random_tracks_round_trip(track: Track) -> None:
    doc = track_to_dict(track)
    assert_tracks_close(track_from_dict(doc), track)
    assert_tracks_close(track_from_json_text(json.dumps(doc)), track)
    assert_tracks_close(track_from_dict(copy.deepcopy(doc)), track)


@settings(max_examples=60, deadline=None)
@given(tracks())
def test_schema_accepts_random_written_tracks(track: Track) -> None:
    SCHEMA.validate(json.loads(track_to_json_text(track)))


def test_packaged_default_track_is_valid() -> None:
    res = resources.files("trackdesigner").joinpath("data/default_track.json")
    text = res.read_text(encoding="utf-8")
    SCHEMA.validate(json.loads(text))
    track = track_from_json_text(text)
    assert_tracks_close(track, track_from_json_text(track_to_json_text(track)))


# ---- frames, waypoints, obstacles and the arena (additive keys) -----------------------------

def extended_doc() -> dict[str, Any]:
    doc = base_doc()
    doc["gates"][0]["border"] = 0.16
    doc["gates"][2] = {"name": "W", "position": [7.0, 8.0, 9.0], "shape": "sphere",
                       "radius": 0.3}
    doc["obstacles"] = [
        {"kind": "pole", "position": [1.0, 2.0, 1.5], "radius": 0.05},
        {"kind": "box", "position": [3.0, 0.0, 0.5], "size": [1.0, 2.0, 1.0], "yaw_deg": 30.0},
    ]
    doc["arena"] = {"lower": [-10.0, -10.0, 0.0], "upper": [10.0, 10.0, 12.0]}
    return doc


def test_new_keys_read_and_written_only_when_not_default() -> None:
    track = track_from_dict(extended_doc())
    g0, g1, g2 = track.gates[:3]
    assert (g0.border_m, g0.shape, g0.radius_m) == (0.16, "rectangle", None)
    assert (g1.border_m, g1.shape) == (0.1, "rectangle")
    assert (g2.shape, g2.radius_m, g2.is_sphere) == ("sphere", 0.3, True)
    assert track.obstacles == (Pole((1.0, 2.0, 1.5), 0.05),
                               Box((3.0, 0.0, 0.5), (1.0, 2.0, 1.0), math.radians(30.0)))
    assert track.arena == Arena((-10.0, -10.0, 0.0), (10.0, 10.0, 12.0))
    out = track_to_dict(track)
    assert list(out) == ["format", "name", "closed", "laps", "start", "gates", "obstacles",
                         "arena"]
    assert out["gates"][0]["border"] == 0.16 and "border" not in out["gates"][1]
    assert "shape" not in out["gates"][0] and "radius" not in out["gates"][0]
    assert out["gates"][2] == {"name": "W", "position": [7.0, 8.0, 9.0], "shape": "sphere",
                               "radius": 0.3}
    assert out["obstacles"] == extended_doc()["obstacles"]
    assert out["arena"] == extended_doc()["arena"]
    assert track_from_dict(out) == track
    SCHEMA.validate(out)
    SCHEMA.validate(extended_doc())


def test_documents_without_the_new_keys_are_written_as_before() -> None:
    old_gate_keys = {"name", "position", "yaw_deg", "pitch_deg", "roll_deg", "width", "height"}
    for name in ("five-gate-loop", "flightgoggles-hard", "lsy-2025"):
        track = track_from_json_text((DATA / f"{name}.json").read_text())
        assert track.obstacles == () and track.arena is None
        assert all(g.border_m == 0.1 and g.shape == "rectangle" for g in track.gates)
        text = track_to_json_text(track)
        doc = json.loads(text)
        assert set(doc) <= {"format", "name", "closed", "laps", "start", "gates"}
        assert all(set(g) <= old_gate_keys for g in doc["gates"])
        # stable (as values: a fitted pitch may come back as -0.0, a quirk older than these keys)
        assert json.loads(track_to_json_text(track_from_json_text(text))) == doc


def test_sphere_accepts_and_keeps_orientation_sizes_and_border() -> None:
    doc = {"name": "s", "gates": [{"position": [0, 0, 1], "shape": "sphere", "radius": 0.5,
                                   "yaw_deg": 30.0, "width": 2.0, "height": 2.0,
                                   "border": 0.2}]}
    track = track_from_dict(doc)
    out = track_to_dict(track)["gates"][0]
    assert out["yaw_deg"] == 30.0 and out["width"] == 2.0 and out["border"] == 0.2
    assert track_from_dict(track_to_dict(track)) == track
    explicit = {"name": "r", "gates": [{"position": [0, 0, 1], "shape": "rectangle"}]}
    assert "shape" not in track_to_dict(track_from_dict(explicit))["gates"][0]


# (id, mutation of extended_doc, expected path, expressible in JSON Schema)
NEW_BAD_CASES: list[tuple[str, Callable[[dict[str, Any]], None], str, bool]] = [
    ("zero border", _set("gates[0].border", 0.0), "gates[0].border", True),
    ("huge border", _set("gates[0].border", 101.0), "gates[0].border", True),
    ("string border", _set("gates[0].border", "0.1"), "gates[0].border", True),
    ("unknown shape", _set("gates[0].shape", "circle"), "gates[0].shape", True),
    ("number shape", _set("gates[0].shape", 1), "gates[0].shape", True),
    ("radius on a rectangle", _set("gates[0].radius", 0.3), "gates[0].radius", True),
    ("sphere without radius", _delete("gates[2].radius"), "gates[2].radius", True),
    ("zero radius", _set("gates[2].radius", 0.0), "gates[2].radius", True),
    ("bool radius", _set("gates[2].radius", True), "gates[2].radius", True),
    ("obstacles not a list", _set("obstacles", {"kind": "pole"}), "obstacles", True),
    ("too many obstacles", _set("obstacles", [{"kind": "pole", "position": [0, 0, 1],
                                               "radius": 0.1}] * 1001), "obstacles", True),
    ("obstacle not an object", _set("obstacles[0]", [1, 2, 3]), "obstacles[0]", True),
    ("obstacle without kind", _delete("obstacles[0].kind"), "obstacles[0].kind", True),
    ("unknown kind", _set("obstacles[0].kind", "tree"), "obstacles[0].kind", True),
    ("unknown pole key", _set("obstacles[0].size", [1, 1, 1]), "obstacles[0].size", True),
    ("pole without radius", _delete("obstacles[0].radius"), "obstacles[0].radius", True),
    ("negative pole radius", _set("obstacles[0].radius", -1.0), "obstacles[0].radius", True),
    ("pole top below ground", _set("obstacles[0].position[2]", -0.5),
     "obstacles[0].position[2]", True),
    ("short pole position", _set("obstacles[0].position", [1, 2]), "obstacles[0].position",
     True),
    ("unknown box key", _set("obstacles[1].radius", 1.0), "obstacles[1].radius", True),
    ("box without size", _delete("obstacles[1].size"), "obstacles[1].size", True),
    ("zero box size", _set("obstacles[1].size[2]", 0.0), "obstacles[1].size[2]", True),
    ("string box yaw", _set("obstacles[1].yaw_deg", "30"), "obstacles[1].yaw_deg", True),
    ("nan box centre", _set("obstacles[1].position[0]", float("nan")),
     "obstacles[1].position[0]", False),
    ("arena not an object", _set("arena", [0, 0, 0]), "arena", True),
    ("unknown arena key", _set("arena.centre", [0, 0, 0]), "arena.centre", True),
    ("arena without upper", _delete("arena.upper"), "arena.upper", True),
    ("arena upper below lower", _set("arena.upper[2]", -1.0), "arena.upper[2]", False),
    ("arena flat", _set("arena.upper[0]", -10.0), "arena.upper[0]", False),
]


@pytest.mark.parametrize(("mutate", "path"), [(m, p) for _, m, p, _ in NEW_BAD_CASES],
                         ids=[c[0] for c in NEW_BAD_CASES])
def test_bad_new_fields_name_the_field(mutate: Callable[[dict[str, Any]], None],
                                       path: str) -> None:
    doc = extended_doc()
    mutate(doc)
    with pytest.raises(InvalidTrackError) as info:
        track_from_dict(doc)
    assert info.value.path == path, str(info.value)


@pytest.mark.parametrize("mutate", [m for _, m, _, s in NEW_BAD_CASES if s],
                         ids=[c[0] for c in NEW_BAD_CASES if c[3]])
def test_schema_rejects_bad_new_fields(mutate: Callable[[dict[str, Any]], None]) -> None:
    doc = extended_doc()
    mutate(doc)
    assert not SCHEMA.is_valid(doc)


def test_null_arena_is_no_arena() -> None:
    doc = extended_doc()
    doc["arena"] = None
    assert track_from_dict(doc).arena is None
    SCHEMA.validate(doc)


spheres = st.builds(Gate, position=st.tuples(coords, coords, heights),
                    quaternion_wxyz=st.just((1.0, 0.0, 0.0, 0.0)) | unit_quats,
                    border_m=st.floats(1e-3, 100.0), shape=st.just("sphere"),
                    radius_m=st.floats(1e-3, 100.0), name=st.none() | names)
framed = st.builds(Gate, position=st.tuples(coords, coords, heights), quaternion_wxyz=unit_quats,
                   width_m=st.floats(1e-3, 100.0), border_m=st.just(0.1) | st.floats(1e-3, 100.0))
obstacle_items = st.one_of(
    st.builds(Pole, position=st.tuples(coords, coords, st.floats(1e-3, 1e5)),
              radius_m=st.floats(1e-3, 100.0)),
    st.builds(Box, center=st.tuples(coords, coords, coords),
              size=st.tuples(*[st.floats(1e-3, 1e5)] * 3), yaw_rad=st.floats(-60.0, 60.0)))
small = st.floats(-9e4, 9e4)
arenas = st.none() | st.tuples(small, small, small).map(
    lambda lo: Arena(lo, (lo[0] + 1.0, lo[1] + 2.0, lo[2] + 3.0)))


def arena_around(gate_list: list[Gate], margins: tuple[float, ...]) -> Arena:
    """An arena holding every gate's centre, ``margins`` (6, > 0) beyond them."""
    pts = np.array([g.position for g in gate_list])
    lo = np.maximum(pts.min(axis=0) - np.array(margins[:3]), -1e5)
    hi = np.minimum(pts.max(axis=0) + np.array(margins[3:]), 1e5)
    return Arena(tuple(lo), tuple(hi))


@settings(max_examples=100, deadline=None)
@given(st.lists(spheres | framed, min_size=1, max_size=5), st.lists(obstacle_items, max_size=4),
       arenas, st.booleans(), st.tuples(*[st.floats(1e-3, 100.0)] * 6))
def test_random_extended_tracks_round_trip_exactly(gate_list: list[Gate],
                                                   obstacle_list: list[Pole | Box],
                                                   random_arena: Arena | None, around: bool,
                                                   margins: tuple[float, ...]) -> None:
    """Written and read back unchanged; a layout the reader refuses (a gate outside the arena,
    one an obstacle blocks: check_layout) is refused at the same field (issue 23)."""
    arena = arena_around(gate_list, margins) if around else random_arena
    track = Track("x", tuple(gate_list), obstacles=tuple(obstacle_list), arena=arena)
    doc = json.loads(track_to_json_text(track))
    SCHEMA.validate(doc)
    try:
        check_layout(track)
    except InvalidTrackError as exc:
        with pytest.raises(InvalidTrackError) as info:
            track_from_dict(doc)
        assert info.value.path == exc.path
        return
    back = track_from_dict(doc)
    assert back.arena == track.arena
    for p, q in zip(back.obstacles, track.obstacles, strict=True):  # a yaw to ~1 ulp of degrees
        assert type(p) is type(q)
        if isinstance(p, Box) and isinstance(q, Box):
            assert (p.center, p.size) == (q.center, q.size)
            assert p.yaw_rad == pytest.approx(q.yaw_rad, abs=1e-12)
        else:
            assert p == q
    for a, b in zip(back.gates, track.gates, strict=True):
        assert (a.shape, a.radius_m, a.border_m, a.width_m) == (b.shape, b.radius_m, b.border_m,
                                                                b.width_m)
        np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-9, rtol=0)
