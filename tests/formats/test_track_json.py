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
from trackdesigner.core.track.model import Gate, StartPose, Track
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
names = st.text(min_size=1, max_size=30)
unit_quats = st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(
    lambda q: float(np.linalg.norm(q)) > 1e-3)
gates = st.builds(Gate, position=st.tuples(coords, coords, coords), quaternion_wxyz=unit_quats,
                  width_m=st.floats(1e-3, 100.0), height_m=st.floats(1e-3, 100.0),
                  name=st.none() | names)
starts = st.none() | st.builds(StartPose, position=st.tuples(coords, coords, coords),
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
    if not res.is_file():
        pytest.skip("no default_track.json in the package data")
    text = res.read_text(encoding="utf-8")
    SCHEMA.validate(json.loads(text))
    track = track_from_json_text(text)
    assert_tracks_close(track, track_from_json_text(track_to_json_text(track)))
