"""The published track corpus (trackdesigner/data/tracks, sources in its SOURCES.md): every file
loads with the ordinary reader, round-trips through the writer, and holds what SOURCES.md says
of it (gate counts, waypoint radii, obstacles, arena)."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from trackdesigner.core.track.model import Box, Pole, Track
from trackdesigner.io.files import load_track, track_schema
from trackdesigner.io.formats.lsy import track_from_lsy_toml
from trackdesigner.io.formats.track_json import track_from_dict, track_to_dict

CORPUS = Path(str(resources.files("trackdesigner").joinpath("data/tracks")))
FILES = sorted(p.name for p in CORPUS.glob("*.json"))
DATA = Path(__file__).resolve().parent / "data"

# file: (gates, sphere radius or None if all rectangles, closed, laps, poles, boxes, arena)
FACTS: dict[str, tuple[int, float | None, bool, int, int, int, bool]] = {
    "uzh_split_s_cpc_waypoints.json": (20, 0.3, False, 1, 0, 0, False),
    "uzh_split_s_togt_gates.json": (7, None, True, 3, 0, 0, False),
    "uzh_multistory_arena_penicka.json": (8, 0.3, False, 1, 18, 47 + 13, True),
    "lsy_drone_racing_2025_26.json": (4, None, False, 1, 4, 0, True),
    "lsy_drone_racing_2025_summer.json": (4, None, False, 1, 0, 4, True),
    "iros2022_safe_control_gym.json": (5, None, False, 1, 4, 4, True),
    "alphapilot_2019_final_challenge.json": (11, None, False, 1, 0, 0, False),
    "flightgoggles_challenge_hard.json": (4, None, False, 1, 0, 0, False),
    "bit_fast_fly_n7_loop.json": (7, 0.35, True, 3, 0, 0, False),
}


def load(name: str) -> Track:
    return load_track(CORPUS / name)


def test_every_file_is_described() -> None:
    assert FILES == sorted(FACTS)
    sources = (CORPUS / "SOURCES.md").read_text(encoding="utf-8")
    assert all(f"`{name}`" in sources for name in FILES)


@pytest.mark.parametrize("name", FILES)
def test_loads_validates_and_round_trips(name: str) -> None:
    track = load(name)
    raw = json.loads((CORPUS / name).read_text(encoding="utf-8"))
    jsonschema.Draft202012Validator(track_schema()).validate(raw)
    written = track_to_dict(track)
    assert written == raw  # the writer reproduces every value and key of the file
    assert track_from_dict(written) == track


@pytest.mark.parametrize("name", FILES)
def test_facts_from_sources(name: str) -> None:
    n_gates, radius, closed, laps, n_poles, n_boxes, has_arena = FACTS[name]
    track = load(name)
    assert (len(track.gates), track.closed, track.laps) == (n_gates, closed, laps)
    assert sum(isinstance(o, Pole) for o in track.obstacles) == n_poles
    assert sum(isinstance(o, Box) for o in track.obstacles) == n_boxes
    assert (track.arena is not None) == has_arena
    if radius is not None:
        assert all(g.shape == "sphere" and g.radius_m == radius for g in track.gates)
    if has_arena and track.arena is not None:
        assert all(np.all(np.array(g.position) > track.arena.lower)
                   and np.all(np.array(g.position) < track.arena.upper) for g in track.gates)


def test_cpc_waypoints_are_the_split_s_sequence() -> None:
    track = load("uzh_split_s_cpc_waypoints.json")
    names = [g.name for g in track.gates]
    expected = ([f"L1G{i}" for i in range(1, 8)] + [f"L2G{i}" for i in range(1, 8)]
                + [f"L3G{i}" for i in range(1, 6)])
    assert names[:19] == expected
    togt = load("uzh_split_s_togt_gates.json")
    assert track.gates[19].position == togt.gates[5].position  # end = gate 6
    assert all(g.width_m == g.height_m == 2.4 and g.border_m == 0.1 for g in togt.gates)
    assert len(togt.passages) == 21


def test_penicka_obstacles_and_arena() -> None:
    track = load("uzh_multistory_arena_penicka.json")
    poles = [o for o in track.obstacles if isinstance(o, Pole)]
    assert all(p.position[2] == 2.8 and p.radius_m == 0.1 for p in poles)
    assert track.arena is not None and track.arena.upper[2] == 5.575


def test_lsy_files_frames_obstacles_and_arenas() -> None:
    now = load("lsy_drone_racing_2025_26.json")
    assert all((g.width_m, g.height_m, g.border_m) == (0.4, 0.4, 0.16) for g in now.gates)
    assert all(isinstance(o, Pole) and o.radius_m == 0.015 and o.position[2] == 1.55
               for o in now.obstacles)
    assert now.arena is not None
    assert (now.arena.lower, now.arena.upper) == ((-2.5, -1.5, -0.001), (2.5, 1.5, 2.0))
    summer = load("lsy_drone_racing_2025_summer.json")
    assert all(g.border_m == 0.09 for g in summer.gates)
    assert all(isinstance(o, Box) and o.size == (0.1, 0.1, 1.4) and o.center[2] == 0.7
               for o in summer.obstacles)
    assert summer.arena is not None and summer.arena.upper == (3.0, 3.0, 2.5)


def test_lsy_importer_reproduces_the_current_season_file() -> None:
    """level2.toml has the nominal layout of levels 0-2 (SOURCES.md); without safety limits."""
    ref = load("lsy_drone_racing_2025_26.json")
    ours = track_from_lsy_toml((DATA / "level2.toml").read_text())
    assert ours.obstacles == ref.obstacles
    for g, r in zip(ours.gates, ref.gates, strict=True):
        assert (g.name, g.position, g.width_m, g.height_m, g.border_m) == (
            r.name, r.position, r.width_m, r.height_m, r.border_m)
        np.testing.assert_allclose(g.yaw_pitch_roll_deg, r.yaw_pitch_roll_deg, atol=1e-3)
    assert ours.start is not None and ref.start is not None
    assert ours.start.position == ref.start.position


def test_iros_gates_goal_and_obstacles() -> None:
    track = load("iros2022_safe_control_gym.json")
    assert all(g.border_m == 0.05 and g.shape == "rectangle" for g in track.gates[:4])
    assert track.gates[4].shape == "sphere" and track.gates[4].radius_m == 0.15
    poles = [o for o in track.obstacles if isinstance(o, Pole)]
    assert all(p.position[2] == 0.925 and p.radius_m == 0.05 for p in poles)
    assert track.arena is not None and track.arena.lower == (-3.0, -3.0, -0.1)


def test_flightgoggles_files_keep_the_default_border() -> None:
    for name in ("alphapilot_2019_final_challenge.json", "flightgoggles_challenge_hard.json"):
        assert all(g.border_m == 0.1 for g in load(name).gates)
    assert [g.name for g in load("flightgoggles_challenge_hard.json").gates] == [
        "Gate2", "Gate13", "Gate9", "Gate1"]


def test_only_the_togt_gates_reach_into_the_ground() -> None:
    """No published gate's centre is below the ground (the reader refuses that); the TOGT
    file's 2.4 m gates at 0.8-1.2 m reach into it (its source gives no frame, the 0.1 m
    default border is ours): a warning, not a refusal."""
    from trackdesigner.core.track.checks import ground_warnings

    warned = {name: ground_warnings(load(name)) for name in FILES}
    assert {name for name, w in warned.items() if w} == {"uzh_split_s_togt_gates.json"}
    assert warned["uzh_split_s_togt_gates.json"] == tuple(
        f"the frame of {g} reaches {d} m into the ground"
        for g, d in (("Gate2", "0.30"), ("Gate3", "0.10"), ("Gate5", "0.50"),
                     ("Gate6", "0.10"), ("Gate7", "0.10")))
