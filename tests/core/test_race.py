"""Race referee: passages in course order, frame / ground / bounds crashes, lap times."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.frames import quat_from_euler_zyx
from trackdesigner.core.sim.referee import CrashReason, RaceConfig, Referee
from trackdesigner.core.track.model import Arena, Box, Gate, Pole, Track

SPEED = 10.0  # m/s along every test path
# default config: opening half width 1.0, frame ring to 1.25, slab |x| <= 0.025 + 0.15
SLAB = 0.025 + 0.15


def gate(pos: tuple[float, float, float], yaw: float = 0.0, pitch: float = 0.0,
         w: float = 2.0, h: float = 1.5) -> Gate:
    return Gate(pos, tuple(quat_from_euler_zyx(yaw, pitch, 0.0)), w, h)


def one_gate() -> Track:
    return Track("one", (gate((0.0, 0.0, 5.0)),))


def polyline(points: list, step_m: float = 0.05, speed: float = SPEED,
             t0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Samples every ~``step_m`` along the corners at constant ``speed`` from time ``t0``."""
    pts = np.asarray(points, dtype=float)
    out, dist = [pts[:1]], [np.zeros(1)]
    travelled = 0.0
    for a, b in itertools.pairwise(pts):
        length = float(np.linalg.norm(b - a))
        n = max(1, int(np.ceil(length / step_m)))
        s = np.arange(1, n + 1) / n
        out.append(a + s[:, None] * (b - a))
        dist.append(travelled + s * length)
        travelled += length
    return np.vstack(out), t0 + np.concatenate(dist) / speed


def fly(ref: Referee, pos: np.ndarray, times: np.ndarray, chunk: int = 20) -> None:
    """Feed the path in overlapping pieces of ``chunk`` steps, as the simulator does."""
    for i in range(0, max(1, len(pos) - 1), chunk):
        ref.update(pos[i:i + chunk + 1], times[i:i + chunk + 1])


def test_passage_inside_the_opening_counts_at_the_interpolated_time() -> None:
    ref = Referee(one_gate())
    # 0.3 m sample spacing: x = 0 falls between samples (x = -4.9 + 0.3 k never hits 0)
    pos, t = polyline([(-4.9, 0.3, 5.2), (5.0, 0.3, 5.2)], step_m=0.3)
    fly(ref, pos, t, chunk=3)
    assert ref.finished and not ref.crashed and ref.gates_total == 1
    assert ref.passage_times_s == pytest.approx((4.9 / SPEED,), abs=1e-12)
    assert ref.next_gate == 1 and ref.lap_times_s == pytest.approx((4.9 / SPEED,))


def test_crossing_time_of_a_tilted_gate_matches_the_plane_intersection() -> None:
    g = gate((1.0, 2.0, 6.0), yaw=0.6, pitch=-0.4)
    ref = Referee(Track("tilted", (g,)))
    p0 = g.center - 4.0 * g.axis + 0.2 * g.rotation[:, 1] + np.array([0.3, -0.2, 0.1])
    p1 = g.center + 4.0 * g.axis + np.array([0.2, 0.3, -0.2])
    pos, t = polyline([p0, p1], step_m=0.37, t0=1.5)
    fly(ref, pos, t)
    v = (p1 - p0) / np.linalg.norm(p1 - p0) * SPEED
    t_expected = 1.5 + g.axis @ (g.center - p0) / (g.axis @ v)
    assert ref.finished
    assert ref.passage_times_s[0] == pytest.approx(t_expected, abs=1e-12)


def test_beside_the_gate_neither_counts_nor_crashes() -> None:
    ref = Referee(one_gate())
    fly(ref, *polyline([(-5.0, 2.0, 5.0), (5.0, 2.0, 5.0)]))
    assert ref.gates_passed == 0 and not ref.crashed and not ref.finished
    assert ref.lap_times_s == ()


def test_wrong_direction_does_not_count_but_a_later_forward_pass_does() -> None:
    ref = Referee(one_gate())
    pos, t = polyline([(5.0, 0.0, 5.0), (-5.0, 0.0, 5.0), (-5.0, 3.0, 5.0), (5.0, 3.0, 5.0),
                       (5.0, 0.0, 5.0)])
    fly(ref, pos, t)
    assert ref.gates_passed == 0 and not ref.crashed
    fly(ref, *polyline([(5.0, 0.0, 5.0), (5.0, 0.0, 7.0), (-5.0, 0.0, 7.0), (-5.0, 0.0, 5.0),
                        (5.0, 0.0, 5.0)], t0=float(t[-1])))
    assert ref.finished and not ref.crashed


def test_grazing_the_frame_inside_the_opening_crashes_at_slab_entry() -> None:
    ref = Referee(one_gate())
    # y = 0.95 is inside the 1.0 half-width opening but within r = 0.15 of the frame
    fly(ref, *polyline([(-5.0, 0.95, 5.0), (5.0, 0.95, 5.0)], step_m=0.3))
    assert ref.crashed and ref.crash_reason is CrashReason.GATE_FRAME
    assert ref.gates_passed == 0 and not ref.finished
    assert ref.crash_time_s == pytest.approx((5.0 - SLAB) / SPEED, abs=1e-12)


def test_fast_drone_cannot_tunnel_through_the_frame_between_samples() -> None:
    ref = Referee(one_gate())
    pos, t = polyline([(-5.25, 1.1, 5.0), (5.25, 1.1, 5.0)], step_m=0.5)
    assert not np.any(np.abs(pos[:, 0]) <= SLAB)  # no sample lies inside the frame slab
    fly(ref, pos, t)
    assert ref.crash_reason is CrashReason.GATE_FRAME and ref.gates_passed == 0


def test_a_gate_that_is_not_next_still_crashes() -> None:
    track = Track("two", (gate((0.0, 0.0, 5.0)), gate((0.0, 6.0, 5.0))))
    ref = Referee(track)
    fly(ref, *polyline([(-5.0, 6.0 - 1.1, 5.0), (5.0, 6.0 - 1.1, 5.0)]))
    assert ref.crash_reason is CrashReason.GATE_FRAME


def test_gates_out_of_order_are_not_counted() -> None:
    track = Track("two", (gate((0.0, 0.0, 5.0)), gate((0.0, 6.0, 5.0))))
    ref = Referee(track)
    fly(ref, *polyline([(-5.0, 6.0, 5.0), (5.0, 6.0, 5.0)]))  # gate 1 first: ignored
    assert ref.gates_passed == 0 and not ref.crashed
    fly(ref, *polyline([(5.0, 6.0, 5.0), (5.0, 3.0, 5.0), (-5.0, 3.0, 5.0), (-5.0, 0.0, 5.0),
                        (5.0, 0.0, 5.0), (5.0, 3.0, 5.0), (-5.0, 3.0, 5.0), (-5.0, 6.0, 5.0),
                        (5.0, 6.0, 5.0)], t0=10.0))
    assert ref.gates_passed == 2 and ref.finished and not ref.crashed
    assert ref.passage_times_s == pytest.approx((10.0 + 21.0 / SPEED, 10.0 + 47.0 / SPEED))


def loop_track(laps: int) -> Track:
    """Gate 0 flown +x at y = 0, gate 1 flown -x at y = 6; the loop is a 10 x 6 rectangle."""
    return Track("loop", (gate((0.0, 0.0, 5.0)), gate((0.0, 6.0, 5.0), yaw=np.pi)),
                 closed=True, laps=laps)


LOOP = [(-5.0, 0.0, 5.0), (5.0, 0.0, 5.0), (5.0, 6.0, 5.0), (-5.0, 6.0, 5.0), (-5.0, 0.0, 5.0)]


def test_closed_track_counts_laps_and_lap_times() -> None:
    ref = Referee(loop_track(3))
    pos, t = polyline(LOOP * 3, step_m=0.07)
    half = len(pos) // 2  # mid lap 2
    fly(ref, pos[: half + 1], t[: half + 1])
    assert ref.gates_passed == 3 and ref.lap_times_s == pytest.approx((21.0 / SPEED,))
    fly(ref, pos[half:], t[half:])
    assert ref.finished and not ref.crashed and ref.gates_total == 6
    expected = [(5.0 + 32.0 * k) / SPEED for k in range(3)]
    expected = sorted(expected + [(21.0 + 32.0 * k) / SPEED for k in range(3)])
    assert ref.passage_times_s == pytest.approx(expected, abs=1e-9)
    assert ref.lap_times_s == pytest.approx((21.0 / SPEED, 32.0 / SPEED, 32.0 / SPEED))


def test_one_long_segment_passes_a_repeated_gate_only_once() -> None:
    track = Track("solo", (gate((0.0, 0.0, 5.0)),), closed=True, laps=2)
    ref = Referee(track)
    ref.update(np.array([[-5.0, 0.0, 5.0], [5.0, 0.0, 5.0]]), np.array([0.0, 1.0]))
    assert ref.gates_passed == 1 and ref.passage_times_s == pytest.approx((0.5,))


def test_ground_crash_after_take_off_but_not_at_a_resting_start() -> None:
    ref = Referee(one_gate())
    for k in range(50):  # resting on the ground at the start
        z = 0.01 if k % 2 else 0.0
        ref.update(np.array([[-5.0, 0.0, z]] * 3), np.array([0.1 * k, 0.1 * k, 0.1 * k + 0.1]))
    assert not ref.crashed
    pos, t = polyline([(-5.0, 0.0, 0.0), (-5.0, 0.0, 0.08), (-5.0, 0.0, 0.0)], t0=5.0)
    fly(ref, pos, t)  # a hop below the take-off height is still resting
    assert not ref.crashed
    pos, t = polyline([(-5.0, 0.0, 0.0), (-5.0, 0.0, 1.0), (-4.0, 0.0, 0.0)], t0=10.0)
    fly(ref, pos, t)
    assert ref.crash_reason is CrashReason.GROUND
    down = np.hypot(1.0, 1.0)
    t_expected = 10.0 + (1.0 + down * (1.0 - 0.02)) / SPEED  # reaching z = ground + epsilon
    assert ref.crash_time_s == pytest.approx(t_expected, abs=1e-12)


def test_sinking_below_the_floor_is_a_ground_crash_even_at_rest() -> None:
    ref = Referee(one_gate())
    ref.update(np.array([[0.0, -5.0, 0.0], [0.0, -5.0, -0.5]]), np.array([0.0, 1.0]))
    assert ref.crash_reason is CrashReason.GROUND


@pytest.mark.parametrize("end,t_out", [((-5.0, 0.0, 20.0), 10.0 / SPEED),
                                       ((-5.0, 20.0, 5.0), 10.0 / SPEED),
                                       ((-30.0, 0.0, 5.0), 10.0 / SPEED)])
def test_leaving_the_bounds_crashes_where_the_box_is_left(end: tuple, t_out: float) -> None:
    # box: gate (0, 0, 5) and the first sample (-5, 0, 5), +-10 m: x in [-15, 10], |y| <= 10,
    # z <= 15 (the floor is the ground rule)
    ref = Referee(one_gate(), RaceConfig(bounds_margin_m=10.0))
    fly(ref, *polyline([(-5.0, 0.0, 5.0), end], step_m=1.3))
    assert ref.crash_reason is CrashReason.OUT_OF_BOUNDS and ref.gates_passed == 0
    assert ref.crash_time_s == pytest.approx(t_out, abs=1e-12)


def test_non_finite_positions_are_out_of_bounds() -> None:
    ref = Referee(one_gate())
    ref.update(np.array([[-5.0, 0.0, 5.0], [np.nan, 0.0, 5.0]]), np.array([0.0, 0.01]))
    assert ref.crash_reason is CrashReason.OUT_OF_BOUNDS and ref.crash_time_s == 0.01


def test_a_crash_stops_further_counting_even_within_the_same_update() -> None:
    track = Track("two", (gate((0.0, 0.0, 5.0)), gate((10.0, 0.0, 5.0)), gate((20.0, 0.0, 5.0))))
    ref = Referee(track)
    # through gate 0, into the frame of gate 1, then (as if unhurt) through gate 2
    pos, t = polyline([(-5.0, 0.0, 5.0), (5.0, 0.0, 5.0), (5.0, 0.9, 5.0), (25.0, 0.9, 5.0)])
    ref.update(pos, t)
    assert ref.gates_passed == 1 and ref.crash_reason is CrashReason.GATE_FRAME
    crash_t = ref.crash_time_s
    assert crash_t == pytest.approx((10.0 + 0.9 + 5.0 - SLAB) / SPEED)
    fly(ref, *polyline([(5.0, 0.0, 5.0), (25.0, 0.0, 5.0)], t0=10.0))
    assert ref.gates_passed == 1 and ref.crash_time_s == crash_t


def test_the_result_is_final_after_the_last_passage() -> None:
    ref = Referee(one_gate())
    fly(ref, *polyline([(-5.0, 0.0, 5.0), (5.0, 0.0, 5.0), (5.0, 0.0, 0.0)]))
    assert ref.finished and not ref.crashed


def test_bad_input_is_refused() -> None:
    ref = Referee(one_gate())
    with pytest.raises(ValueError, match="positions"):
        ref.update(np.zeros((3, 2)), np.zeros(3))
    with pytest.raises(ValueError, match="positions"):
        ref.update(np.zeros((3, 3)), np.zeros(2))
    with pytest.raises(ValueError, match="non-decreasing"):
        ref.update(np.ones((3, 3)), np.array([0.0, 2.0, 1.0]))
    with pytest.raises(InvalidOptionError, match="drone_radius_m"):
        RaceConfig(drone_radius_m=-0.1)
    with pytest.raises(InvalidOptionError, match="bounds_margin_m"):
        RaceConfig(bounds_margin_m=float("nan"))


coord = st.floats(-4.0, 4.0, allow_nan=False)
angle = st.floats(-np.pi, np.pi, allow_nan=False)


@st.composite
def gate_and_line(draw: st.DrawFn, crossing: bool = False
                  ) -> tuple[Gate, np.ndarray, np.ndarray, int]:
    """A random gate and a segment aimed near its opening, either direction; unless
    ``crossing`` it may stop short of the plane or start beyond it."""
    w, h = draw(st.floats(0.3, 3.0)), draw(st.floats(0.3, 3.0))
    g = Gate((draw(coord), draw(coord), 30.0 + draw(coord)),
             tuple(quat_from_euler_zyx(draw(angle), draw(st.floats(-1.4, 1.4)), draw(angle))),
             w, h)
    aim = np.array([0.0, draw(st.floats(-w, w)), draw(st.floats(-h, h))])
    sign = 1.0 if draw(st.booleans()) else -1.0
    d = np.array([sign * draw(st.floats(0.1, 1.0)), draw(coord) / 4.0, draw(coord) / 4.0])
    if crossing:
        s0, s1 = draw(st.floats(0.01, 4.0)), draw(st.floats(0.01, 4.0))
    else:
        s0 = draw(st.floats(-1.0, 4.0))
        s1 = draw(st.floats(0.05, 5.0)) - s0
    p0 = g.center + g.rotation @ (aim - s0 * d)
    p1 = g.center + g.rotation @ (aim + s1 * d)
    return g, p0, p1, draw(st.integers(1, 25))


def gate_coords(g: Gate, p: np.ndarray) -> np.ndarray:
    return g.rotation.T @ (p - g.center)


@settings(max_examples=300, deadline=None)
@given(gate_and_line())
def test_straight_line_counted_iff_it_crosses_forward_inside_the_opening(
        case: tuple[Gate, np.ndarray, np.ndarray, int]) -> None:
    g, p0, p1, n = case
    a, b = gate_coords(g, p0), gate_coords(g, p1)
    assume(abs(a[0]) > 5e-4 and abs(b[0]) > 5e-4)  # else the crossing is ill-conditioned
    crosses = a[0] < 0.0 < b[0]
    f = a[0] / (a[0] - b[0]) if a[0] != b[0] else 0.0
    y, z = a[1:] + f * (b[1:] - a[1:])
    assume(abs(abs(y) - g.width_m / 2) > 1e-6 and abs(abs(z) - g.height_m / 2) > 1e-6)
    expected = crosses and abs(y) <= g.width_m / 2 and abs(z) <= g.height_m / 2
    ref = Referee(Track("h", (g,)), RaceConfig(frame_border_m=0.0, frame_depth_m=0.0,
                                               drone_radius_m=0.0))
    s = np.linspace(0.0, 1.0, n + 1)
    ref.update(p0 + s[:, None] * (p1 - p0), 2.0 * s)
    assert not ref.crashed
    assert ref.finished == expected
    if expected:
        assert ref.passage_times_s[0] == pytest.approx(2.0 * f, abs=1e-9)


@settings(max_examples=300, deadline=None)
@given(gate_and_line(crossing=True))
def test_crossing_the_plane_on_the_frame_ring_always_crashes(
        case: tuple[Gate, np.ndarray, np.ndarray, int]) -> None:
    g, p0, p1, n = case
    cfg = RaceConfig()
    a, b = gate_coords(g, p0), gate_coords(g, p1)
    assume(abs(a[0]) > 5e-4 and abs(b[0]) > 5e-4)
    f = a[0] / (a[0] - b[0])
    y, z = np.abs(a[1:] + f * (b[1:] - a[1:]))
    r = cfg.drone_radius_m
    border = g.border_m if cfg.frame_border_m is None else cfg.frame_border_m  # None: the gate's
    in_outer = y < g.width_m / 2 + border + r - 1e-9 and z < g.height_m / 2 + border + r - 1e-9
    in_inner = y < g.width_m / 2 - r + 1e-9 and z < g.height_m / 2 - r + 1e-9
    ref = Referee(Track("h", (g,)), cfg)
    s = np.linspace(0.0, 1.0, n + 1)
    ref.update(p0 + s[:, None] * (p1 - p0), 2.0 * s)
    if in_outer and not in_inner:  # however coarse the sampling
        assert ref.crash_reason is CrashReason.GATE_FRAME
    if ref.finished:  # a counted passage went through the opening shrunk by the radius
        assert a[0] < 0.0 and in_inner


# ---- per-gate frames, sphere gates, obstacles, the arena --------------------------------------

def test_each_gate_has_its_own_border_unless_the_config_overrides_it() -> None:
    wide = Gate((0.0, 0.0, 5.0), width_m=2.0, height_m=1.5, border_m=0.5, name="G4")
    path = polyline([(-5.0, 1.5, 5.0), (5.0, 1.5, 5.0)])  # |y| = 1.5: on a 0.5 m frame ring
    ref = Referee(Track("w", (wide,)))
    fly(ref, *path)
    assert ref.crash_reason is CrashReason.GATE_FRAME and ref.crash_index == 0
    assert ref.crash_detail == "the frame of G4"
    assert ref.crash_time_s == pytest.approx((5.0 - SLAB) / SPEED, abs=1e-9)
    ref = Referee(Track("w", (wide,)), RaceConfig(frame_border_m=0.1))  # 1.5 > 1.0 + 0.1 + 0.15
    fly(ref, *path)
    assert not ref.crashed and ref.crash_detail is None and ref.crash_index is None
    unnamed = Referee(Track("w", (gate((0.0, 0.0, 5.0)),)), RaceConfig(frame_border_m=0.5))
    fly(unnamed, *path)
    assert unnamed.crash_detail == "the frame of gate 1"
    assert RaceConfig().frame_border_m is None


def sphere(pos: tuple[float, float, float], radius: float = 0.3) -> Gate:
    return Gate(pos, shape="sphere", radius_m=radius)


def test_sphere_gates_pass_within_the_radius_timed_where_the_path_enters() -> None:
    track = Track("s", (sphere((0.0, 0.0, 5.0)), sphere((10.0, 0.0, 5.0))))
    ref = Referee(track)
    ref.update(np.array([[-5.0, 0.2, 5.0], [15.0, 0.2, 5.0]]), np.array([0.0, 2.0]))
    assert ref.finished and not ref.crashed  # one long segment: both, in order
    entry = np.sqrt(0.3 ** 2 - 0.2 ** 2)
    assert ref.passage_times_s == pytest.approx(((5.0 - entry) / 10.0, (15.0 - entry) / 10.0),
                                                abs=1e-12)
    ref = Referee(track)
    fly(ref, *polyline([(-5.0, 0.31, 5.0), (15.0, 0.31, 5.0)]))
    assert ref.gates_passed == 0 and not ref.crashed
    ref = Referee(Track("s", (sphere((0.0, 0.0, 5.0)),)))
    fly(ref, *polyline([(0.0, 5.0, 5.0), (0.0, -5.0, 5.0)]))  # any direction, and no frame
    assert ref.finished and ref.passage_times_s == pytest.approx((4.7 / SPEED,), abs=1e-9)


def test_sphere_gates_keep_the_course_order() -> None:
    track = Track("s", (sphere((10.0, 0.0, 5.0)), sphere((0.0, 0.0, 5.0))))
    ref = Referee(track)
    ref.update(np.array([[-5.0, 0.0, 5.0], [15.0, 0.0, 5.0]]), np.array([0.0, 2.0]))
    assert ref.gates_passed == 1 and ref.passage_times_s == pytest.approx((1.47,))  # not G1
    ref.update(np.array([[15.0, 0.0, 5.0], [-5.0, 0.0, 5.0]]), np.array([2.0, 4.0]))
    assert ref.finished and ref.passage_times_s == pytest.approx((1.47, 3.47))


def test_pole_crash_is_found_between_coarse_samples() -> None:
    pole = Pole((0.0, 0.0, 3.0), 0.1)
    track = Track("p", (gate((10.0, 0.0, 2.0)),), obstacles=(pole,))
    ref = Referee(track)
    ref.update(np.array([[-5.0, 0.2, 2.0], [5.0, 0.2, 2.0]]), np.array([0.0, 1.0]))
    assert ref.crash_reason is CrashReason.OBSTACLE and ref.crash_detail == "pole 1 (obstacles[0])"
    x = -np.sqrt(0.25 ** 2 - 0.2 ** 2)  # the centre 0.1 + 0.15 from the axis
    assert ref.crash_time_s == pytest.approx((x + 5.0) / 10.0, abs=1e-9)
    ref = Referee(track)  # over the top (3.0 + 0.15 < 3.2)
    ref.update(np.array([[-5.0, 0.0, 3.2], [5.0, 0.0, 3.2]]), np.array([0.0, 1.0]))
    assert not ref.crashed


def test_box_crash_follows_the_yaw_and_ends_the_race() -> None:
    box = Box((0.0, 0.0, 1.0), (2.0, 0.2, 2.0), np.pi / 2)  # turned: long along world y
    track = Track("b", (gate((-3.0, 0.0, 1.0)), gate((3.0, 0.0, 1.0))),
                  obstacles=(Pole((0.0, 9.0, 1.0), 0.1), box))
    ref = Referee(track)
    fly(ref, *polyline([(-5.0, 0.8, 1.0), (5.0, 0.8, 1.0)]))
    assert ref.crash_reason is CrashReason.OBSTACLE and ref.crash_detail == "box 2 (obstacles[1])"
    assert ref.crash_index == 1 and ref.gates_passed == 1  # the second gate is behind the box
    assert ref.crash_time_s == pytest.approx((5.0 - 0.1 - 0.15) / SPEED, abs=1e-9)
    unturned = Track("b", track.gates, obstacles=(Box((0.0, 0.0, 1.0), (2.0, 0.2, 2.0)),))
    ref = Referee(unturned)
    fly(ref, *polyline([(-5.0, 0.8, 1.0), (5.0, 0.8, 1.0)]))
    assert ref.finished and not ref.crashed


def _brute_first_touch(o: Pole | Box, a: np.ndarray, b: np.ndarray, r: float) -> float | None:
    s = np.linspace(0.0, 1.0, 20001)
    p = a + s[:, None] * (b - a)
    if isinstance(o, Pole):
        dr = np.maximum(np.hypot(p[:, 0] - o.position[0], p[:, 1] - o.position[1])
                        - o.radius_m, 0.0)
        dz = np.maximum(np.maximum(p[:, 2] - o.position[2], -p[:, 2]), 0.0)
        d = np.hypot(dr, dz)
    else:
        c, sn = np.cos(o.yaw_rad), np.sin(o.yaw_rad)
        q = p - np.array(o.center)
        local = np.stack([c * q[:, 0] + sn * q[:, 1], -sn * q[:, 0] + c * q[:, 1], q[:, 2]], 1)
        d = np.linalg.norm(np.maximum(np.abs(local) - np.array(o.size) / 2, 0.0), axis=1)
    hit = np.nonzero(d <= r)[0]
    return float(s[hit[0]]) if hit.size else None


obstacles_st = st.one_of(
    st.builds(Pole, position=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(0.2, 3)),
              radius_m=st.floats(0.01, 0.5)),
    st.builds(Box, center=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(0.5, 2)),
              size=st.tuples(st.floats(0.05, 2), st.floats(0.05, 2), st.floats(0.05, 2)),
              yaw_rad=st.floats(-3.2, 3.2)))
points = st.tuples(st.floats(-4, 4), st.floats(-4, 4), st.floats(0.5, 4))


@settings(max_examples=200, deadline=None)
@given(obstacles_st, points, points)
def test_obstacle_contact_along_a_segment_matches_dense_sampling(o: Pole | Box, a: tuple,
                                                                 b: tuple) -> None:
    pa, pb = np.array(a), np.array(b)
    r = 0.15
    expected = _brute_first_touch(o, pa, pb, r)
    far = gate((50.0, 50.0, 3.0))
    ref = Referee(Track("o", (far,), obstacles=(o,)), RaceConfig(bounds_margin_m=100.0,
                                                                 ground_epsilon_m=0.0,
                                                                 takeoff_height_m=0.0))
    ref.update(np.array([pa, pb]), np.array([0.0, 1.0]))
    got = ref.crash_time_s if ref.crash_reason is CrashReason.OBSTACLE else None
    step = 1.0 / 20000
    if expected is None:  # only a graze thinner than the sampling may be missed by the brute
        assert got is None or _brute_first_touch(o, pa, pb, r + 1e-3) is not None
    else:
        assert got is not None and got <= expected + 1e-9 and got >= expected - step - 1e-9


def test_arena_keeps_the_drone_sphere_inside() -> None:
    arena = Arena((-10.0, -2.0, 0.0), (10.0, 2.0, 6.0))
    track = Track("a", (gate((0.0, 0.0, 5.0)),), arena=arena)
    ref = Referee(track)
    fly(ref, *polyline([(-5.0, 0.0, 5.0), (-5.0, 3.0, 5.0)], step_m=0.7))
    assert ref.crash_reason is CrashReason.OUT_OF_BOUNDS
    assert ref.crash_detail == "the arena's bounds"
    assert ref.crash_time_s == pytest.approx((2.0 - 0.15) / SPEED, abs=1e-12)
    ref = Referee(track)  # the ceiling, less the radius
    fly(ref, *polyline([(-5.0, 0.0, 5.0), (-5.0, 0.0, 6.5)], step_m=0.7))
    assert ref.crash_time_s == pytest.approx((1.0 - 0.15) / SPEED, abs=1e-12)
    ref = Referee(Track("a", track.gates))  # no arena: the widened box of the gate and start
    fly(ref, *polyline([(-5.0, 0.0, 5.0), (-5.0, 3.0, 5.0), (-5.0, 0.0, 5.0), (5.0, 0.0, 5.0)]))
    assert ref.finished and not ref.crashed
    ref = Referee(track)  # resting on the ground inside: the floor is the ground rule
    ref.update(np.array([[-5.0, 0.0, 0.0], [-5.0, 0.0, 0.01]]), np.array([0.0, 0.1]))
    assert not ref.crashed
    ref = Referee(track)  # a start outside the arena is out at once
    ref.update(np.array([[-5.0, 5.0, 1.0], [-5.0, 5.0, 1.0]]), np.array([0.0, 0.1]))
    assert ref.crash_reason is CrashReason.OUT_OF_BOUNDS and ref.crash_time_s == 0.0


def test_crash_details_of_the_ground_and_the_track_bounds() -> None:
    ref = Referee(one_gate())
    ref.update(np.array([[0.0, -5.0, 0.0], [0.0, -5.0, -0.5]]), np.array([0.0, 1.0]))
    assert ref.crash_detail == "the ground" and ref.crash_index is None
    ref = Referee(one_gate())
    ref.update(np.array([[-5.0, 0.0, 5.0], [-5.0, 0.0, 50.0]]), np.array([0.0, 1.0]))
    assert ref.crash_detail == "the track's bounds"
