"""The continuous-time clearance check: hand-made geometry, lines, dives, tunnelling, the
built-in track and the UZH Split-S."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.frames import quat_from_euler_zyx
from trackdesigner.core.planning import clearance as cl
from trackdesigner.core.planning.clearance import (
    ClearanceConfig,
    box_clearance,
    check_clearance,
    frame_clearance,
    pole_clearance,
)
from trackdesigner.core.planning.feasibility import ViolationKind, check_feasibility
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.track.model import Arena, Box, Gate, Pole, StartPose, Track
from trackdesigner.core.vehicle.params import get_vehicle
from trackdesigner.io.builtin import default_track
from trackdesigner.io.files import load_track

CFG = ClearanceConfig()  # r = 0.15, margin 0.05: R = 0.2, spacing 1.25 cm
R = CFG.required_m
SPLIT_S = "trackdesigner/data/tracks/uzh_split_s_togt_gates.json"
FAR_GATE = Gate((500.0, 500.0, 50.0))


def _poly(durations: list[float], coefficients: list[list[list[float]]]) -> Trajectory:
    """Trajectory from per-segment ascending coefficients [[x...], [y...], [z...]]."""
    d = np.asarray(durations, dtype=float)
    n = max(len(row) for seg in coefficients for row in seg)
    c = np.zeros((len(d), 3, n))
    for s, seg in enumerate(coefficients):
        for a, row in enumerate(seg):
            c[s, a, : len(row)] = row
    return Trajectory(d, c, np.concatenate(([0.0], np.cumsum(d))))


def _line(start: tuple[float, float, float], velocity: tuple[float, float, float],
          duration: float) -> Trajectory:
    return _poly([duration], [[[p, v] for p, v in zip(start, velocity, strict=True)]])


WIDE = Arena((-1.0e4, -1.0e4, 0.0), (1.0e4, 1.0e4, 1.0e4))  # walls far from every test path


def _track(*gates: Gate, obstacles: tuple[Pole | Box, ...] = (), arena: Arena | None = WIDE,
           start: StartPose | None = None) -> Track:
    """A track for paths drawn by hand; its arena keeps the track's own bounds (its box
    widened by 10 m, which a track without an arena has) out of these tests."""
    return Track("test", gates or (FAR_GATE,), obstacles=obstacles, arena=arena, start=start)


def _referee_rule(local: np.ndarray, half: np.ndarray, border: float, half_depth: float,
                  r: float) -> np.ndarray:
    """The referee's box-expanded frame contact (core/sim/referee.py), vectorised."""
    ax, ay, az = np.abs(local[..., 0]), np.abs(local[..., 1]), np.abs(local[..., 2])
    outer = (ay <= half[0] + border + r) & (az <= half[1] + border + r)
    opening = (ay <= half[0] - r) & (az <= half[1] - r)
    return (ax <= half_depth + r) & outer & ~opening


# -- pure geometry ---------------------------------------------------------------------------


def test_frame_clearance_is_the_referees_rule() -> None:
    rng = np.random.default_rng(3)
    local = rng.uniform(-1.5, 1.5, size=(200_000, 3)) * np.array([0.4, 1.0, 1.0])
    half, border, half_depth = np.array([0.75, 0.5]), 0.1, 0.025
    d = frame_clearance(local, np.broadcast_to(half, (local.shape[0], 2)), border, half_depth)
    for r in (0.0, 0.15, 0.3):
        np.testing.assert_array_equal(d <= r, _referee_rule(local, half, border, half_depth, r))


def test_frame_clearance_values() -> None:
    half = np.array([[0.75, 0.75]])
    centre = frame_clearance(np.zeros((1, 3)), half, 0.1, 0.025)
    assert centre[0] == pytest.approx(0.75)  # to the nearest bar, the opening's half size
    inside_bar = frame_clearance(np.array([[0.0, 0.0, -0.8]]), half, 0.1, 0.025)
    assert inside_bar[0] == pytest.approx(-0.025)  # the bar's centre: half the depth to exit
    beside = frame_clearance(np.array([[0.0, 0.0, -1.35]]), half, 0.1, 0.025)
    assert beside[0] == pytest.approx(0.5)  # 0.5 m below the bar


def test_pole_and_box_clearance_against_brute_force() -> None:
    rng = np.random.default_rng(5)
    pts = rng.uniform(-3.0, 3.0, size=(300, 3)) + np.array([0.0, 0.0, 2.0])
    # a pole at (0.5, -0.2), radius 0.3, top 2.5: sample its solid densely
    g = rng.uniform(size=(400_000, 3))
    solid = np.column_stack([0.5 + 0.3 * np.sqrt(g[:, 0]) * np.cos(2 * np.pi * g[:, 1]),
                             -0.2 + 0.3 * np.sqrt(g[:, 0]) * np.sin(2 * np.pi * g[:, 1]),
                             2.5 * g[:, 2]])
    d = pole_clearance(pts, np.array([0.5, -0.2]), 2.5, 0.3)
    brute = np.array([np.min(np.linalg.norm(solid - p, axis=1)) for p in pts])
    outside = d > 0.05
    np.testing.assert_allclose(d[outside], brute[outside], atol=0.03)
    # a box 2 x 0.4 x 1 at (1, 1, 1), yawed 30 degrees
    yaw = math.radians(30.0)
    u = rng.uniform(-0.5, 0.5, size=(400_000, 3)) * np.array([2.0, 0.4, 1.0])
    c, s = math.cos(yaw), math.sin(yaw)
    box = np.column_stack([c * u[:, 0] - s * u[:, 1], s * u[:, 0] + c * u[:, 1], u[:, 2]]) + 1.0
    d = box_clearance(pts, np.array([1.0, 1.0, 1.0]), np.array([2.0, 0.4, 1.0]), yaw)
    brute = np.array([np.min(np.linalg.norm(box - p, axis=1)) for p in pts])
    outside = d > 0.05
    np.testing.assert_allclose(d[outside], brute[outside], atol=0.03)


def test_speed_bounds_bound_the_speed() -> None:
    traj = plan_trajectory(load_track(SPLIT_S),
                           timing=TimingSpec(speed_mps=8.0)).trajectory
    bounds = cl.speed_bounds(traj, 4)
    t = np.linspace(0.0, traj.duration_s, 200_001)
    speed = np.linalg.norm(traj.evaluate(t, 1), axis=1)
    seg = np.searchsorted(traj.segment_start_times_s, t, side="right") - 1
    quarter = (t - traj.segment_start_times_s[seg]) / (traj.durations_s[seg] / 4)
    assert np.all(speed <= bounds[seg, np.minimum(quarter, 3).astype(int)] + 1e-9)
    assert bounds.max() < 1.5 * speed.max()


# -- lines, dives and obstacles --------------------------------------------------------------


def test_line_under_the_lower_frame_bar_is_found_with_its_depth() -> None:
    gate = Gate((0.0, 0.0, 2.0), name="G1")  # 1.5 m opening, 0.1 m border: bar z 1.15-1.25
    v = 4.0
    traj = _line((-5.0, 0.0, 1.1), (v, 0.0, 0.0), 2.5)  # 5 cm under the bar, at x = 0: t 1.25
    (hit,) = check_clearance(_track(gate), traj, CFG)
    assert hit.kind is ViolationKind.GATE_FRAME
    assert (hit.gate, hit.name) == (0, "G1")
    assert hit.worst_value == pytest.approx(0.05, abs=1e-9)
    assert hit.depth_m == pytest.approx(R - 0.05, abs=1e-9)
    half_slab = CFG.frame_depth_m / 2 + R  # clearance < R while |x| < depth/2 + R
    assert hit.t_start_s == pytest.approx(1.25 - half_slab / v, abs=1e-5)
    assert hit.t_end_s == pytest.approx(1.25 + half_slab / v, abs=1e-5)
    assert hit.describe() == "clips the frame of G1 by 0.15 m in segment 0 (t 1.19-1.31 s)"
    assert hit.to_dict()["name"] == "G1" and hit.to_dict()["gate"] == 0


def test_line_through_the_opening_centre_is_clear() -> None:
    gate = Gate((0.0, 0.0, 2.0), name="G1")
    assert check_clearance(_track(gate), _line((-5.0, 0.0, 2.0), (4.0, 0.0, 0.0), 2.5),
                           CFG) == []
    # a tilted, yawed gate, flown along its axis
    q = quat_from_euler_zyx(0.7, -0.4, 0.2)
    tilted = Gate((1.0, 2.0, 3.0), tuple(q), name="T")
    axis = tilted.axis
    traj = _line(tuple(tilted.center - 3 * axis), tuple(3.0 * axis), 2.0)
    assert check_clearance(_track(tilted), traj, CFG) == []


def test_other_gates_frames_are_checked() -> None:
    g1, g2 = Gate((0.0, 0.0, 2.0), name="A"), Gate((5.0, 0.0, 2.8), name="B")
    traj = _line((-3.0, 0.0, 2.0), (4.0, 0.0, 0.0), 3.0)  # through A's centre, B's bottom bar
    (hit,) = check_clearance(_track(g1, g2), traj, CFG)
    assert (hit.gate, hit.name) == (1, "B")
    assert hit.worst_value == pytest.approx(-0.025, abs=1e-5)


def test_sphere_gates_have_no_frame() -> None:
    sphere = Gate((0.0, 0.0, 2.0), shape="sphere", radius_m=0.5)
    traj = _line((-5.0, 0.0, 1.2), (4.0, 0.0, 0.0), 2.5)  # where a frame's bottom bar would be
    assert check_clearance(_track(sphere), traj, CFG) == []


def test_a_dive_below_the_ground_is_found_with_its_interval() -> None:
    # z = 2 - 3t + t^2 on [0, 3]: lowest -0.25 m at t = 1.5, below R where t^2 - 3t + 1.8 < 0
    traj = _poly([3.0], [[[0.0, 1.0], [0.0], [2.0, -3.0, 1.0]]])
    (dip,) = check_clearance(_track(), traj, CFG)
    root = math.sqrt(9.0 - 4.0 * (2.0 - R))
    assert dip.kind is ViolationKind.GROUND
    assert dip.t_start_s == pytest.approx((3.0 - root) / 2, abs=1e-5)
    assert dip.t_end_s == pytest.approx((3.0 + root) / 2, abs=1e-5)
    assert dip.worst_value == pytest.approx(-0.25, abs=1e-5)
    assert dip.describe() == "dips 0.25 m below the ground in segment 0 (t 0.83-2.17 s)"


def test_a_pole_crossed_between_two_samples_is_found() -> None:
    pole = Pole((0.0, 0.0, 3.0), 0.01)
    v = 100.0
    traj = _line((-50.37, 0.0, 1.0), (v, 0.0, 0.0), 1.0)  # at the pole at t = 0.5037 s
    _, p10 = traj.sample(0.01)  # a 10 ms grid jumps 1 m at a time: it misses the pole
    assert np.all(pole_clearance(p10, np.zeros(2), 3.0, 0.01) >= R)
    (hit,) = check_clearance(_track(obstacles=(pole,)), traj, CFG)
    assert (hit.kind, hit.obstacle, hit.obstacle_kind) == (ViolationKind.OBSTACLE, 0, "pole")
    half = 0.01 + R
    assert hit.t_start_s == pytest.approx(0.5037 - half / v, abs=1e-6)
    assert hit.t_end_s == pytest.approx(0.5037 + half / v, abs=1e-6)
    assert hit.worst_value == pytest.approx(-0.01, abs=1e-5)
    assert hit.describe().startswith("hits pole 1 (obstacles[0]) by 0.2")
    # over the top of the pole: clear
    assert check_clearance(_track(obstacles=(pole,)),
                           _line((-50.0, 0.0, 3.25), (v, 0.0, 0.0), 1.0), CFG) == []


def test_a_yawed_box() -> None:
    yaw = math.pi / 4
    box = Box((0.0, 0.0, 1.0), (2.0, 0.2, 2.0), yaw)  # a thin wall along the diagonal
    along = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    normal = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    v = 2.0
    start = -3.0 * along + 0.25 * normal + np.array([0.0, 0.0, 1.0])  # 0.15 m from the wall
    traj = _line(tuple(start), tuple(v * along), 3.0)
    track = _track(obstacles=(Pole((30.0, 30.0, 1.0), 0.1), box))
    (hit,) = check_clearance(track, traj, CFG)
    assert (hit.obstacle, hit.obstacle_kind) == (1, "box")
    assert hit.worst_value == pytest.approx(0.15, abs=1e-9)
    reach = 1.0 + math.sqrt(R**2 - 0.15**2)  # beyond the ends, the rounded corner
    assert hit.t_start_s == pytest.approx((3.0 - reach) / v, abs=1e-5)
    assert hit.t_end_s == pytest.approx((3.0 + reach) / v, abs=1e-5)
    # unturned, the same line crosses the wall at an angle: a different, shorter contact
    (crossing,) = check_clearance(_track(obstacles=(Box((0.0, 0.0, 1.0), (2.0, 0.2, 2.0)),)),
                                  traj, CFG)
    assert crossing.worst_value < 0.0
    assert crossing.t_end_s - crossing.t_start_s < hit.t_end_s - hit.t_start_s


def test_leaving_the_arena() -> None:
    arena = Arena((-10.0, -10.0, 0.0), (10.0, 10.0, 5.0))
    traj = _line((0.0, 0.0, 2.0), (0.0, 1.0, 2.0), 2.0)  # up to z = 6
    (out,) = check_clearance(_track(arena=arena), traj, CFG)
    assert out.kind is ViolationKind.ARENA
    assert out.worst_value == pytest.approx(-1.0, abs=1e-3)
    assert out.t_start_s == pytest.approx((3.0 - R) / 2.0, abs=1e-5)
    assert out.t_end_s == pytest.approx(2.0)
    assert out.describe().startswith("leaves the arena by 1.00 m")
    inside = _line((0.0, 0.0, 2.0), (1.0, 1.0, 0.5), 2.0)
    assert check_clearance(_track(arena=arena), inside, CFG) == []


def test_the_arena_floor_is_the_ground() -> None:
    arena = Arena((-10.0, -10.0, 1.0), (10.0, 10.0, 5.0))  # as for the referee: the sides, top
    traj = _line((0.0, 0.0, 2.0), (1.0, 0.0, -1.0), 1.5)  # down to z = 0.5
    assert check_clearance(_track(arena=arena), traj, CFG) == []


def test_take_off_from_the_ground() -> None:
    start = StartPose((0.0, 0.0, 0.0))
    climb = _poly([2.0, 1.0], [[[0.0, 0.0, 0.1], [0.0], [0.0, 0.0, 0.5]],
                               [[0.4, 0.4], [0.0], [2.0, 2.0]]])
    assert check_clearance(_track(start=start), climb, CFG) == []
    # without a start pose the same path is too low at first
    (low,) = check_clearance(_track(), climb, CFG)
    assert low.kind is ViolationKind.GROUND and low.t_start_s == 0.0
    assert low.t_end_s == pytest.approx(math.sqrt(2 * R), abs=1e-5)
    # sinking below the start while taking off counts
    sink = _poly([2.0, 1.0], [[[0.0, 0.0, 0.1], [0.0], [0.0, -0.2, 1.0]],
                              [[0.4, 0.4], [0.0], [3.6, 2.0]]])
    (dip,) = check_clearance(_track(start=start), sink, CFG)
    assert dip.kind is ViolationKind.GROUND
    assert dip.worst_value == pytest.approx(-0.01, abs=1e-6)
    assert dip.t_end_s == pytest.approx(0.2, abs=1e-4)
    # skimming along the ground after the take-off segment counts
    skim = _poly([1.0, 2.0], [[[0.0, 1.0], [0.0], [0.0, 0.1]], [[1.0, 1.0], [0.0], [0.1]]])
    (flat,) = check_clearance(_track(start=start), skim, CFG)
    assert flat.t_start_s == pytest.approx(1.0, abs=1e-4) and flat.t_end_s == 3.0
    assert flat.describe().startswith("flies too low: 0.10 m above the ground, needs 0.20 m")


def test_config_is_validated() -> None:
    for bad in ({"margin_m": 0.0}, {"drone_radius_m": -0.1}, {"sample_fraction": 1.5},
                {"frame_depth_m": math.nan}, {"margin_m": True}):
        with pytest.raises(InvalidOptionError):
            ClearanceConfig(**bad)
    assert ClearanceConfig(0.2, 0.1).spacing_m == pytest.approx(0.025)


# -- real tracks -----------------------------------------------------------------------------


def _brute_force_runs(track: Track, traj: Trajectory, n: int) -> list[tuple[str, float, float,
                                                                             float]]:
    """(kind, start, end, min clearance) of every run below R on a uniform grid of n times."""
    v_bound = cl.speed_bounds(traj).max(axis=1)
    t = np.linspace(0.0, traj.duration_s, n)
    p = traj.evaluate(t)
    out = []
    for body in cl._track_bodies(track, traj, CFG, v_bound):
        for j in range(body.n):
            d = body.clearance(p, t, np.full(t.shape, j))
            edges = np.diff(np.concatenate(([0], (d < R).astype(np.int8), [0])))
            for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1,
                            strict=True):
                out.append((body.kind.value, float(t[a]), float(t[b]), float(d[a:b + 1].min())))
    return sorted(out, key=lambda x: x[1])


def test_the_uzh_split_s_goes_below_the_ground() -> None:
    track = load_track(SPLIT_S)
    assert len(track.gates) == 7
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=8.0),
                           repair=False).trajectory  # the paper's path
    found = check_clearance(track, traj, CFG)
    dips = [v for v in found if v.kind is ViolationKind.GROUND]
    assert len(dips) >= 3  # the Split-S of every lap
    assert min(v.worst_value for v in dips) < -5.0
    # every run a 0.2 ms grid sees, the check reports, with the same interval
    brute = _brute_force_runs(track, traj, 150_001)
    deep = [b for b in brute if b[3] < R - CFG.spacing_m]
    assert deep
    for kind, t0, t1, worst in deep:
        match = [v for v in found if v.kind.value == kind and v.t_start_s <= t1
                 and v.t_end_s >= t0]
        assert len(match) == 1
        assert match[0].t_start_s == pytest.approx(t0, abs=2e-4)
        assert match[0].t_end_s == pytest.approx(t1, abs=2e-4)
        assert match[0].worst_value == pytest.approx(worst, abs=CFG.spacing_m)
    report = check_feasibility(traj, get_vehicle("racer").limits, track=track)
    assert report.flyable is False and not report.feasible
    assert {v.kind for v in report.violations} >= {ViolationKind.GROUND}


def test_the_built_in_track_at_8_mps_is_clear() -> None:
    track = default_track()
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=8.0),
                           repair=False).trajectory
    assert check_clearance(track, traj, CFG) == []


def test_a_track_without_an_arena_keeps_to_its_bounds() -> None:
    """The referee's bounds (the track's box widened by 10 m) are checked like an arena."""
    track = Track("bounded", (Gate((0.0, 0.0, 2.0)), Gate((10.0, 0.0, 2.0))))
    inside = _line((0.0, 0.0, 2.0), (5.0, 0.0, 0.0), 2.0)
    assert check_clearance(track, inside, CFG) == []
    out = _line((5.0, 0.0, 2.0), (0.0, 8.0, 0.0), 2.0)  # y = 16 m: 6 m beyond the bounds
    (leave,) = check_clearance(track, out, CFG)
    assert leave.kind is ViolationKind.ARENA
    assert leave.worst_value == pytest.approx(-6.0, abs=1e-3)


def test_the_take_off_waiver_covers_the_whole_first_segment_of_several_pieces() -> None:
    """A first segment of several polynomials (a repaired or race line): the take-off rule
    lasts until the path first reaches the clearance in that segment, not only in its first
    piece. The same climb split into three pieces is checked as in one."""
    from trackdesigner.core.planning.trajectory import Trajectory
    from trackdesigner.core.track.model import Gate, StartPose, Track

    track = Track("hop", (Gate((3.0, 0.0, 1.0), width_m=1.0, height_m=1.0),),
                  start=StartPose((0.0, 0.0, 0.01), 0.0))
    config = ClearanceConfig(drone_radius_m=0.05)
    # z(t) = 0.01 + 0.99 t^2 (x 3 t): a slow climb from the ground, 1 m in 1 s
    coef = np.zeros((1, 3, 6))
    coef[0, 0, 1] = 3.0
    coef[0, 2, 0], coef[0, 2, 2] = 0.01, 0.99
    one = Trajectory(np.array([1.0]), coef, np.array([1.0]))
    assert not check_clearance(track, one, config)
    # the same polynomial in three pieces of 0.05, 0.25 and 0.7 s
    cuts = np.array([0.0, 0.05, 0.3, 1.0])
    pieces = []
    for a in cuts[:-1]:
        c = np.zeros((3, 6))
        for axis in range(3):  # re-expand p(a + tau) in powers of tau
            poly = np.polynomial.Polynomial(coef[0, axis])
            shifted = poly(np.polynomial.Polynomial([a, 1.0]))
            c[axis, :shifted.coef.size] = shifted.coef
        pieces.append(c)
    three = Trajectory(np.diff(cuts), np.array(pieces), np.array([1.0]), pieces=(3,))
    t = np.linspace(0, 1, 11)
    assert np.allclose(three.evaluate(t), one.evaluate(t))
    assert not check_clearance(track, three, config)


# -- passage depth ---------------------------------------------------------------------------

def test_a_path_that_touches_a_gates_plane_and_turns_back_has_no_depth() -> None:
    gate = Gate((0.0, 0.0, 2.0))
    track = _track(gate)
    through = _line((-2.0, 0.0, 2.0), (1.0, 0.0, 0.0), 4.0)
    through = Trajectory(through.durations_s, through.coefficients, np.array([2.0]))
    assert cl.passage_depths_m(track, through)[0] == pytest.approx(2.0, abs=1e-9)
    # x(t) = d - a (t - 2)^2: through the plane at t = 2 - sqrt(d / a), only d beyond it
    a, d = 1.0, 1e-3
    touch = _poly([4.0], [[[d - 4.0 * a, 4.0 * a, -a], [0.0], [2.0]]])
    touch = Trajectory(touch.durations_s, touch.coefficients, np.array([2.0 - math.sqrt(d / a)]))
    assert cl.passage_depths_m(track, touch)[0] == pytest.approx(d, rel=0.05)
    sphere = _track(Gate((0.0, 0.0, 2.0), shape="sphere", radius_m=0.3))
    assert cl.passage_depths_m(sphere, through)[0] == math.inf


def test_the_split_s_lower_gate_is_flown_through_not_touched() -> None:
    """The TOGT Split-S within the limits: at the default gate speed bound the first plan only
    touches the lower gate's plane (0.1 mm beyond it at 0.19 m/s); the pipeline plans again
    with a 1 m/s bound and every passage goes through by more than the clearance."""
    from trackdesigner.core.planning.minsnap import PlannerOptions
    from trackdesigner.core.planning.pipeline import PASS_RETRY_SPEED_MPS, plan_trajectory

    track = load_track(SPLIT_S)
    cpc = get_vehicle("cpc")
    limits, config = cpc.limits, ClearanceConfig(drone_radius_m=2.0 * cpc.arm_length_m)
    options = PlannerOptions(hover=True, yaw="zero")  # the cpc yaws at 0.3 rad/s at most
    first = plan_trajectory(track, options, TimingSpec(mode="limits"), limits=limits,
                            clearance=config)
    assert first.min_gate_speed_mps == PASS_RETRY_SPEED_MPS
    depths = cl.passage_depths_m(track, first.trajectory)
    assert depths.min() >= config.required_m, depths
    assert first.feasibility is not None and first.feasibility.feasible
    # the bound given outright: no second plan, the same path
    direct = plan_trajectory(track, replace(options, min_gate_speed_mps=1.0),
                             TimingSpec(mode="limits"), limits=limits, clearance=config)
    assert np.allclose(direct.trajectory.gate_times_s, first.trajectory.gate_times_s)
