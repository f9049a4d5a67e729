"""FlightGoggles and lsy_drone_racing importers: the samples in tests/data against the reference
JSONs, geometry of the fitted gate frames, and every malformed input's named error."""

from __future__ import annotations

import itertools
import math
import random
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.geometry.frames import quat_from_euler_zyx, rotmat_from_quat
from trackdesigner.core.track.model import Arena, Pole, Track
from trackdesigner.io.formats.flightgoggles import track_from_flightgoggles
from trackdesigner.io.formats.lsy import track_from_lsy_toml
from trackdesigner.io.formats.track_json import track_from_json_text

DATA = Path(__file__).resolve().parents[1] / "data"  # copies of the samples, see SOURCES.md


def sample(name: str) -> str:
    """A sample file's text, from tests/data (a missing file fails the test)."""
    return (DATA / name).read_text(encoding="utf-8")


def test_every_sample_cites_its_source() -> None:
    sources = (DATA / "SOURCES.md").read_text(encoding="utf-8")
    files = sorted(p.name for p in DATA.iterdir() if p.name != "SOURCES.md")
    assert files, "tests/data is empty"
    assert [f for f in files if f"| `{f}` |" not in sources] == []


def fg_track(**kw: object) -> Track:
    return track_from_flightgoggles(sample("challenge_hard.yaml"),
                                    sample("nominal_gate_locations.yaml"), **kw)  # type: ignore[arg-type]


# ---- FlightGoggles ------------------------------------------------------------------------

def test_flightgoggles_sample_matches_reference() -> None:
    ours, ref = fg_track(), track_from_json_text(sample("flightgoggles-hard.json"))
    library = yaml.safe_load(sample("nominal_gate_locations.yaml"))
    assert ours.name == "Challenge Hard"  # the reference was renamed "flightgoggles-hard"
    assert (ours.closed, ours.laps) == (ref.closed, ref.laps)
    assert [g.name for g in ours.gates] == [g.name for g in ref.gates]
    for g, r in zip(ours.gates, ref.gates, strict=True):
        corners = np.array(library[g.name]["nominal_location"])
        np.testing.assert_allclose(g.position, corners.mean(axis=0), atol=1e-12)
        assert g.yaw_pitch_roll_deg[0] == pytest.approx(r.yaw_pitch_roll_deg[0], abs=0.01)
        if g.name == "Gate2":
            # Known error in the reference: its x (2.0892) and width (4.689) are not those of
            # the corners, whose x span 0.8248..3.8348 (mean 2.3298, width 3.01).
            assert g.position[0] == pytest.approx(2.32982, abs=1e-5)
            assert (g.width_m, g.height_m) == pytest.approx((3.01, 3.2275), abs=1e-6)
            assert r.position[0] == pytest.approx(2.0892) and r.width_m == pytest.approx(4.689)
            continue
        np.testing.assert_allclose(g.position, r.position, atol=1e-3)
        assert (g.width_m, g.height_m) == pytest.approx((r.width_m, r.height_m), abs=1e-3)
    assert ours.start is not None and ref.start is not None
    assert ours.start.position == ref.start.position
    # init_pose's quaternion (0, 0, -0.707, 0.707) is -90° once normalised; the reference's
    # -89.98° comes from using it un-normalised (|q| = 0.99985).
    assert math.degrees(ours.start.yaw_rad) == pytest.approx(-90.0, abs=1e-9)
    assert math.degrees(ref.start.yaw_rad) == pytest.approx(-89.98)


def test_flightgoggles_frames_fit_the_corners_and_the_course() -> None:
    track = fg_track()
    library = yaml.safe_load(sample("nominal_gate_locations.yaml"))
    assert track.start is not None
    points = [np.array(track.start.position), *(g.center for g in track.gates)]
    for i, g in enumerate(track.gates):
        rot = g.rotation
        np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)
        assert np.linalg.det(rot) == pytest.approx(1.0)
        assert rot[2, 2] > 0.0  # local z up-ish
        local = (np.array(library[g.name]["nominal_location"]) - g.center) @ rot
        np.testing.assert_allclose(local[:, 0], 0.0, atol=1e-3)  # corners in the gate plane
        np.testing.assert_allclose(np.abs(local[:, 1]), g.width_m / 2, atol=1e-3)
        np.testing.assert_allclose(np.abs(local[:, 2]), g.height_m / 2, atol=1e-3)
        nxt = points[i + 2] if i + 2 < len(points) else points[i + 1]
        assert np.dot(g.axis, nxt - points[i]) > 0.0  # flown from previous towards next


def test_flightgoggles_names() -> None:
    assert fg_track(name="mine").name == "mine"
    challenge = yaml.safe_load(sample("challenge_hard.yaml"))
    del challenge["challenge_name"]
    t = track_from_flightgoggles(yaml.safe_dump(challenge), sample("nominal_gate_locations.yaml"))
    assert t.name == "flightgoggles"


def _square_corners(yaw: float, pitch: float, roll: float, w: float, h: float,
                    centre: np.ndarray, rng: random.Random) -> list[list[float]]:
    rot = rotmat_from_quat(quat_from_euler_zyx(yaw, pitch, roll))
    corners = [[float(v) for v in centre + rot @ np.array([0.0, sy * w / 2, sz * h / 2])]
               for sy, sz in itertools.product((-1, 1), repeat=2)]
    rng.shuffle(corners)
    return corners


@settings(max_examples=80, deadline=None)
@given(st.floats(-3.1, 3.1), st.floats(-1.0, 1.0), st.floats(-0.7, 0.7),
       st.floats(0.2, 5.0), st.floats(0.2, 5.0), st.integers(0, 2**31))
def test_flightgoggles_recovers_random_gate_poses(yaw: float, pitch: float, roll: float,
                                                   w: float, h: float, seed: int) -> None:
    centre = np.array([3.0, -2.0, 6.0])  # high enough that the start stays above the ground
    axis = rotmat_from_quat(quat_from_euler_zyx(yaw, pitch, roll))[:, 0]
    start = centre - 5.0 * axis
    library = {"GateA": {"nominal_location": _square_corners(yaw, pitch, roll, w, h, centre,
                                                              random.Random(seed))}}
    challenge = {"gate_names": ["GateA"],
                 "flightgoggles_uav_dynamics": {"init_pose": [*start.tolist(), 0, 0, 0, 1]}}
    gate = track_from_flightgoggles(yaml.safe_dump(challenge), yaml.safe_dump(library)).gates[0]
    np.testing.assert_allclose(gate.rotation, rotmat_from_quat(quat_from_euler_zyx(
        yaw, pitch, roll)), atol=1e-9)
    assert (gate.width_m, gate.height_m) == pytest.approx((w, h), abs=1e-9)


def test_flightgoggles_square_gate_edges_not_principal_axes() -> None:
    """A square's corner covariance is isotropic: the edges still give the right frame."""
    corners = _square_corners(0.4, 0.0, 0.3, 1.0, 1.0, np.zeros(3) + 2, random.Random(1))
    challenge = {"gate_names": ["S"]}
    gate = track_from_flightgoggles(yaml.safe_dump(challenge),
                                    yaml.safe_dump({"S": {"nominal_location": corners}})).gates[0]
    assert (gate.width_m, gate.height_m) == pytest.approx((1.0, 1.0), abs=1e-9)
    # No start and a single gate: the normal's sign is arbitrary, so is the roll's sign.
    assert abs(gate.yaw_pitch_roll_deg[2]) == pytest.approx(math.degrees(0.3), abs=1e-6)


GOOD = "G1: {nominal_location: [[0, 1, 1], [0, 2, 1], [0, 2, 2], [0, 1, 2]]}"


@pytest.mark.parametrize(("challenge", "library", "path"), [
    ("gate_names: [G1", "G1: {nominal_location: []}", "challenge"),
    ("gate_names: [G1]", "G1: {nominal_location: [[0, 0]", "gate library"),
    ("gate_names: !!python/object/apply:os.system ['echo unsafe']", "{}", "challenge"),
    ("[1, 2]", "{}", ""),
    ("timeout: 3", "{}", "gate_names"),
    ("gate_names: G1", "{}", "gate_names"),
    ("gate_names: []", "{}", "gate_names"),
    ("gate_names: [G1, 7]", GOOD, "gate_names[1]"),
    ("gate_names: [G1, G2]", GOOD, "gate_names[1]"),
    ("gate_names: [G1]", "- 1", ""),
    ("gate_names: [G1]", "G1: [1, 2]", "G1"),
    ("gate_names: [G1]", "G1: {perturbation_bound: [0, 0, 0]}", "G1.nominal_location"),
    ("gate_names: [G1]", "G1: {nominal_location: [[0, 1, 1], [0, 2, 1], [0, 2, 2]]}",
     "G1.nominal_location"),
    ("gate_names: [G1]", "G1: {nominal_location: [[0, 1, 1], [0, 2], [0, 2, 2], [0, 1, 2]]}",
     "G1.nominal_location[1]"),
    ("gate_names: [G1]", "G1: {nominal_location: [['a', 1, 1], [0, 2, 1], [0, 2, 2], [0, 1, 2]]}",
     "G1.nominal_location[0][0]"),
    ("gate_names: [G1]", "G1: {nominal_location: [[0, 1, .inf], [0, 2, 1], [0, 2, 2], [0, 1, 2]]}",
     "G1.nominal_location[0][2]"),
    ("gate_names: [G1]", "G1: {nominal_location: [[0, 1, 1], [0, 1, 1], [0, 1, 1], [0, 1, 1]]}",
     "G1.nominal_location"),
    ("gate_names: [G1]", "G1: {nominal_location: [[0, 1, 1], [0, 2, 2], [0, 3, 3], [0, 4, 4]]}",
     "G1.nominal_location"),
    ("gate_names: [G1]", "G1: {nominal_location: [[0, 1, 1], [0, 2, 1], [0, 2, 1], [0, 1, 2]]}",
     "G1.nominal_location"),
    ("gate_names: [G1]", "G1: {nominal_location: [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]}",
     "G1.nominal_location"),
    ("gate_names: [G1]", "G1: {nominal_location: [[0, 0, 0], [0, 200, 0], [0, 200, 1], [0, 0, 1]]}",
     "G1.nominal_location.width"),
    ("gate_names: [G1]\nflightgoggles_uav_dynamics: {init_pose: [0, 0, 1, 0, 0, 1]}",
     GOOD, "flightgoggles_uav_dynamics.init_pose"),
    ("gate_names: [G1]\nflightgoggles_uav_dynamics: {init_pose: [0, 0, 1, 0, 0, 0, 0]}",
     GOOD, "flightgoggles_uav_dynamics.init_pose"),
    ("gate_names: [G1]\nflightgoggles_uav_dynamics: [1]",
     GOOD, "flightgoggles_uav_dynamics"),
    ("gate_names: [G1]\nchallenge_name: 42", GOOD,
     "challenge_name"),
])
def test_flightgoggles_errors_name_the_key(challenge: str, library: str, path: str) -> None:
    with pytest.raises(InvalidTrackError) as info:
        track_from_flightgoggles(challenge, library)
    assert info.value.path == path, str(info.value)


def test_flightgoggles_hints_at_yaml_exponent_strings() -> None:
    lib = "G1: {nominal_location: [[0, 1, 1e0], [0, 2, 1], [0, 2, 2], [0, 1, 2]]}"
    with pytest.raises(InvalidTrackError, match=r"'1e0'.*1\.0e\+5") as info:
        track_from_flightgoggles("gate_names: [G1]", lib)
    assert info.value.path == "G1.nominal_location[0][2]"
    assert track_from_flightgoggles("gate_names: [G1]", lib.replace("1e0", "1.0e+0")).gates


def test_flightgoggles_gate_flown_twice_and_no_start() -> None:
    square = [[0, -1, 0], [0, 1, 0], [0, 1, 2], [0, -1, 2]]
    lib = yaml.safe_dump({"A": {"nominal_location": square},
                          "B": {"nominal_location": [[5, y, z] for _, y, z in square]}})
    t = track_from_flightgoggles("gate_names: [B, A, B]", lib)
    assert [g.name for g in t.gates] == ["B", "A", "B"] and t.start is None
    assert t.gates[0].axis[0] == pytest.approx(-1.0)  # B towards A: -x
    assert t.gates[2].axis[0] == pytest.approx(1.0)  # last: from A towards B: +x


# ---- lsy_drone_racing ---------------------------------------------------------------------

def test_lsy_sample_matches_reference() -> None:
    ours, ref = track_from_lsy_toml(sample("level2.toml")), track_from_json_text(
        sample("lsy-2025.json"))
    assert ours.name == "lsy"
    assert (ours.closed, ours.laps, len(ours.gates)) == (ref.closed, ref.laps, len(ref.gates))
    for g, r in zip(ours.gates, ref.gates, strict=True):
        assert g.name == r.name and g.position == r.position
        assert (g.width_m, g.height_m) == (r.width_m, r.height_m) == (0.4, 0.4)
        # The reference's yaws are rounded approximations of the TOML's radians (within 0.002°).
        np.testing.assert_allclose(g.yaw_pitch_roll_deg, r.yaw_pitch_roll_deg, atol=0.005)
    assert ours.start is not None and ref.start is not None
    assert ours.start.position == ref.start.position and ours.start.yaw_rad == 0.0
    yaws = [g.yaw_pitch_roll_deg[0] for g in ours.gates]
    np.testing.assert_allclose(np.radians(yaws), [-0.78, 2.35, 3.14, 0.0], atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.tuples(st.floats(-3.0, 3.0), st.floats(-1.5, 1.5), st.floats(-3.0, 3.0)))
def test_lsy_rotation_equals_scipy_extrinsic_xyz(rpy: tuple[float, float, float]) -> None:
    text = ("[[env.track.gates]]\npos = [0.0, 0.0, 1.0]\n"
            f"rpy = [{rpy[0]!r}, {rpy[1]!r}, {rpy[2]!r}]\n")
    gate = track_from_lsy_toml(text).gates[0]
    np.testing.assert_allclose(gate.rotation, Rotation.from_euler("xyz", rpy).as_matrix(),
                               atol=1e-12)


def test_lsy_layouts_and_options() -> None:
    section = "[[gates]]\npos = [1, 2, 3]\nrpy = [0, 0, 1.0]\n"
    assert track_from_lsy_toml(section).gates[0].position == (1.0, 2.0, 3.0)
    t = track_from_lsy_toml("[track]\n" + section.replace("[[gates]]", "[[track.gates]]"),
                            name="n", gate_width_m=0.5, gate_height_m=0.6)
    assert (t.name, t.gates[0].width_m, t.gates[0].height_m, t.start) == ("n", 0.5, 0.6, None)
    drone = "[[env.track.drones]]\npos = [0, 0, 0.1]\nrpy = [0.1, 0.0, 0.5]\nvel = [0, 0, 0]\n"
    t = track_from_lsy_toml(section.replace("[[gates]]", "[[env.track.gates]]") + drone)
    assert t.start is not None and t.start.yaw_rad == pytest.approx(0.5)


GATE = "[[env.track.gates]]\npos = [0, 0, 1]\nrpy = [0, 0, 0]\n"


@pytest.mark.parametrize(("text", "kwargs", "path"), [
    ("[env]\nseed = 1\n", {}, "env.track.gates"),
    ("[env.track]\nrandomize = false\n", {}, "env.track.gates"),
    ("x = [1,\n", {}, ""),
    ("[env.track]\ngates = 3\n", {}, "env.track.gates"),
    ("[env.track]\ngates = []\n", {}, "env.track.gates"),
    ("[[env.track.gates]]\nrpy = [0, 0, 0]\n", {}, "env.track.gates[0].pos"),
    ("[[env.track.gates]]\npos = [0, 0]\nrpy = [0, 0, 0]\n", {}, "env.track.gates[0].pos"),
    (GATE + "[[env.track.gates]]\npos = [0, 0, 1]\n", {}, "env.track.gates[1].rpy"),
    ("[[env.track.gates]]\npos = [0, 0, 1]\nrpy = [0, 'a', 0]\n", {}, "env.track.gates[0].rpy[1]"),
    ("[[env.track.gates]]\npos = [0, 0, nan]\nrpy = [0, 0, 0]\n", {}, "env.track.gates[0].pos[2]"),
    (GATE + "[[env.track.drones]]\nrpy = [0, 0, 0]\n", {}, "env.track.drones[0].pos"),
    ("[[env.track.gates]]\npos = [0, 0, 1]\nrpy = [0, 0, 0]\n", {"gate_width_m": 0.0},
     "gate_width_m"),
    ("[[env.track.gates]]\npos = [0, 0, 1]\nrpy = [0, 0, 0]\n", {"name": ""}, "name"),
])
def test_lsy_errors_name_the_key(text: str, kwargs: dict[str, object], path: str) -> None:
    with pytest.raises(InvalidTrackError) as info:
        track_from_lsy_toml(text, **kwargs)  # type: ignore[arg-type]
    assert info.value.path == path, str(info.value)


# ---- frames, obstacles and the arena ----------------------------------------------------------

LIMITS = "[env.track.safety_limits]\npos_limit_low = [-2.5, -1.5, -1e-3]\n" \
         "pos_limit_high = [2.5, 1.5, 2.0]\n"


def test_lsy_poles_border_and_arena() -> None:
    track = track_from_lsy_toml(sample("level2.toml"))
    # lsy's pos is the pole's top (obstacle.xml: the capsule hangs 1.6 m below it)
    assert track.obstacles == tuple(Pole((x, y, 1.55), 0.015) for x, y in
                                    ((0.0, 0.75), (1.0, 0.25), (-1.5, -0.25), (-0.5, -0.75)))
    assert all((g.width_m, g.height_m, g.border_m) == (0.4, 0.4, 0.16) for g in track.gates)
    assert track.arena is None  # level2.toml has no safety limits
    with_limits = track_from_lsy_toml(sample("level2.toml") + LIMITS)
    assert with_limits.arena == Arena((-2.5, -1.5, -0.001), (2.5, 1.5, 2.0))
    custom = track_from_lsy_toml(sample("level2.toml"), gate_border_m=0.09, pole_radius_m=0.05)
    pole = custom.obstacles[0]
    assert custom.gates[0].border_m == 0.09 and isinstance(pole, Pole) and pole.radius_m == 0.05


@pytest.mark.parametrize(("text", "kwargs", "path"), [
    (GATE + "[[env.track.obstacles]]\nrpy = [0, 0, 0]\n", {}, "env.track.obstacles[0].pos"),
    (GATE + "[[env.track.obstacles]]\npos = [0, 0]\n", {}, "env.track.obstacles[0].pos"),
    (GATE + "[[env.track.obstacles]]\npos = [0, 0, -1.0]\n", {},
     "env.track.obstacles[0].position[2]"),
    (GATE + "[env.track]\nobstacles = 3\n", {}, "env.track.obstacles"),
    (GATE + "[env.track.safety_limits]\npos_limit_low = [0, 0, 0]\n", {},
     "env.track.safety_limits.pos_limit_high"),
    (GATE + "[env.track.safety_limits]\npos_limit_low = [0, 0, 0]\n"
            "pos_limit_high = [1, 1, 'a']\n", {}, "env.track.safety_limits.pos_limit_high[2]"),
    (GATE + "[env.track.safety_limits]\npos_limit_low = [0, 0, 0]\n"
            "pos_limit_high = [1, -1, 1]\n", {}, "env.track.safety_limits.pos_limit_high[1]"),
    (GATE, {"gate_border_m": 0.0}, "gate_border_m"),
    (GATE, {"pole_radius_m": -1.0}, "pole_radius_m"),
])
def test_lsy_new_errors_name_the_key(text: str, kwargs: dict[str, object], path: str) -> None:
    with pytest.raises(InvalidTrackError) as info:
        track_from_lsy_toml(text, **kwargs)  # type: ignore[arg-type]
    assert info.value.path == path, str(info.value)


def test_flightgoggles_gates_keep_the_default_border() -> None:
    track = track_from_flightgoggles(sample("challenge_hard.yaml"),
                                     sample("nominal_gate_locations.yaml"))
    assert all(g.border_m == 0.1 and g.shape == "rectangle" for g in track.gates)
    assert track.obstacles == () and track.arena is None
