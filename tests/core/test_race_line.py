"""The race line (core/planning/race.py): MINCO system, gradients, gate sets, the optimisation
and its certification."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.frames import quat_from_euler_zyx
from trackdesigner.core.planning import race
from trackdesigner.core.planning.clearance import ClearanceConfig
from trackdesigner.core.planning.feasibility import check_feasibility
from trackdesigner.core.planning.minsnap import hover_point
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory, time_scaled
from trackdesigner.core.track.model import Gate, Pole, StartPose, Track, with_effective_start
from trackdesigner.core.vehicle.params import get_vehicle

CLEAR = ClearanceConfig(drone_radius_m=0.15)
DATA_TRACKS = Path(__file__).resolve().parents[2] / "trackdesigner" / "data" / "tracks"


def _gate(x: float, y: float, z: float, yaw_deg: float = 0.0) -> Gate:
    return Gate((x, y, z), tuple(quat_from_euler_zyx(math.radians(yaw_deg), 0.0, 0.0)),
                1.5, 1.5)


def _square() -> Track:
    """Four gates round a 16 m square, flown once from rest."""
    return Track("square", (_gate(8, 0, 2, 90), _gate(8, 12, 2, 180), _gate(-4, 12, 2, -90),
                            _gate(-4, 0, 2, 0)),
                 start=StartPose((-1.0, -2.0, 1.0), 0.0))


def _objective(track: Track, pieces: int, hover: bool = False, seed: int = 0
               ) -> tuple[race._Objective, np.ndarray]:
    track = with_effective_start(track)
    opts = race.RaceOptions(pieces=pieces)
    course = race._Course(track, CLEAR, opts, hover_point(track) if hover else None)
    obj = race._Objective(course, get_vehicle("racer").limits, race._Geometry(track, CLEAR),
                          opts)
    x = race._initial_guess(course, None, get_vehicle("racer").limits)
    x = x + 0.05 * np.random.default_rng(seed).standard_normal(x.size)
    obj.w_energy, obj.mu = 1e-6, 10.0
    return obj, x


@pytest.mark.parametrize("pieces,hover", [(1, False), (2, True)])
def test_the_coefficients_interpolate_the_points_and_are_c6(pieces: int, hover: bool) -> None:
    obj, x = _objective(_square(), pieces, hover)
    T, coef = obj.coefficients(x)
    _, b, _, _ = obj.unpack(x)
    e = np.arange(race.NCOEF)
    for i in range(T.size - 1):
        for k in range(7):  # derivatives 0..6 continuous at every junction
            end = np.sum(race._FF[k][:, None] * coef[i] * np.where(
                e >= k, T[i] ** np.maximum(e - k, 0), 0.0)[:, None], axis=0)
            start = math.factorial(k) * coef[i + 1, k]
            assert np.allclose(end, start, atol=1e-6 * max(1.0, float(np.abs(end).max())))
        assert np.allclose(coef[i + 1, 0], b[4 + 8 * i])  # through the junction's point
    assert np.allclose(coef[0, 0], obj.course.p0) and np.allclose(coef[0, 1:4], 0.0)


@pytest.mark.parametrize("pieces,hover", [(1, False), (2, True), (3, False)])
def test_the_gradient_matches_finite_differences(pieces: int, hover: bool) -> None:
    track = Track("posts", _square().gates, start=_square().start,
                  obstacles=(Pole((8.0, 6.0, 4.0), 0.3),))
    obj, x = _objective(track, pieces, hover, seed=pieces)
    J, _ = obj(x)
    assert _gradient_checked(obj, x, min(x.size, 40), seed=7) >= 20 and J > 0


def _gradient_checked(obj: race._Objective, x: np.ndarray, count: int, seed: int) -> int:
    """Central differences of the objective at ``count`` random coordinates of ``x`` against
    its analytic gradient (relative 2e-3 of the larger, or of a thousandth of the gradient's
    largest entry); how many were checked."""
    _, g = obj(x)
    rng = np.random.default_rng(seed)
    checked = 0
    for i in rng.choice(x.size, size=count, replace=False):
        h = 1e-5 * max(1.0, abs(x[i]))
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        fd = (obj(xp)[0] - obj(xm)[0]) / (2 * h)
        scale = max(abs(fd), abs(g[i]), 1e-3 * np.abs(g).max())
        assert abs(g[i] - fd) <= 2e-3 * scale, (i, g[i], fd)
        checked += 1
    return checked


def test_passage_points_stay_inside_the_shrunk_opening_and_the_sphere() -> None:
    track = Track("mixed", (_gate(8, 0, 2, 30), Gate((16.0, 4.0, 2.0), shape="sphere",
                                                     radius_m=0.4)),
                  start=StartPose((0.0, 0.0, 2.0), 0.0))
    course = race._Course(track, CLEAR, race.RaceOptions(), None)
    rng = np.random.default_rng(1)
    req = CLEAR.required_m
    for _ in range(200):
        x = np.zeros(course.size)
        x[course.o_xi:course.o_free] = 10.0 * rng.standard_normal(course.o_free - course.o_xi)
        pts, _ = course.passage_points(x)
        g = track.gates[0]
        local = np.array(g.rotation).T @ (pts[0] - np.array(g.position))
        assert abs(local[0]) < 1e-12  # on the gate's plane
        assert abs(local[1]) <= 0.75 - req + 1e-12 and abs(local[2]) <= 0.75 - req + 1e-12
        assert np.linalg.norm(pts[1] - np.array(track.gates[1].position)) <= 0.4 + 1e-12
    centre = race._Course(track, CLEAR, race.RaceOptions(passage="centre"), None)
    pts, _ = centre.passage_points(np.zeros(centre.size))
    assert np.allclose(pts, [g.position for g in track.gates])


def test_options_are_checked() -> None:
    with pytest.raises(InvalidOptionError, match="pieces"):
        race.RaceOptions(pieces=0)
    with pytest.raises(InvalidOptionError, match="limit_margin"):
        race.RaceOptions(limit_margin=1.5)
    with pytest.raises(InvalidOptionError, match="passage"):
        race.RaceOptions(passage="edge")  # type: ignore[arg-type]
    assert race.RaceOptions(pieces=1).budget == race.PREVIEW_ITERATIONS
    with pytest.raises(InvalidOptionError, match="race"):
        plan_trajectory(_square(), timing=TimingSpec(mode="race"))  # no limits given


def test_the_race_line_is_faster_and_certified() -> None:
    """Against the within-limits minimum-snap plan on the same track and vehicle: a faster
    lap, every limit and clearance kept (the same continuous-time check), every gate passed
    inside its opening."""
    track = _square()
    limits = get_vehicle("racer").limits
    slow = plan_trajectory(track, timing=TimingSpec(mode="limits"), limits=limits,
                           clearance=CLEAR)
    fast = plan_trajectory(track, timing=TimingSpec(mode="race", limit_margin=0.95,
                                                    pieces=2), limits=limits, clearance=CLEAR)
    assert fast.race is not None and fast.feasibility is not None
    assert fast.feasibility.feasible, fast.feasibility.violations
    lap_fast = float(fast.trajectory.gate_times_s[-1])
    lap_slow = float(slow.trajectory.gate_times_s[-1])
    assert lap_fast < 0.9 * lap_slow, (lap_fast, lap_slow)
    traj = fast.trajectory
    assert traj.pieces == (2,) * traj.segment_durations_s.size
    for gi, t in zip(track.passages, traj.gate_times_s, strict=True):
        g = track.gates[gi]
        local = np.array(g.rotation).T @ (traj.evaluate(t) - np.array(g.position))
        assert abs(local[0]) < 1e-6
        assert max(abs(local[1]), abs(local[2])) <= 0.75 - CLEAR.required_m + 1e-6
        v = np.array(g.rotation).T @ traj.evaluate(t, 1)
        assert v[0] > 0  # crossed the gate's way
    again = check_feasibility(traj, limits, track=with_effective_start(track), clearance=CLEAR)
    assert again.feasible


def test_a_cancelled_line_stops_early_and_says_so() -> None:
    track = with_effective_start(_square())
    calls = []

    def progress(fraction: float, message: str) -> bool:
        calls.append(fraction)
        return len(calls) < 5

    line = race.optimise_race_line(track, get_vehicle("racer").limits, CLEAR,
                                   race.RaceOptions(pieces=1), progress=progress)
    assert line.cancelled and line.iterations <= 6 and len(calls) == 5
    assert all(0.0 <= f <= 1.0 for f in calls)


def test_time_scaling_keeps_the_path() -> None:
    line = race.optimise_race_line(with_effective_start(_square()), get_vehicle("racer").limits,
                                   CLEAR, race.RaceOptions(pieces=1, max_iterations=50))
    traj = line.trajectory
    slow = time_scaled(traj, 1.7)
    t = np.linspace(0.0, traj.duration_s, 50)
    assert np.allclose(slow.evaluate(1.7 * t), traj.evaluate(t), atol=1e-9)
    assert np.allclose(slow.evaluate(1.7 * t, 1), traj.evaluate(t, 1) / 1.7, atol=1e-9)
    assert np.isclose(slow.duration_s, 1.7 * traj.duration_s)


@pytest.mark.parametrize("name", ["uzh_multistory_arena_penicka", "lsy_drone_racing_2025_summer",
                                  "iros2022_safe_control_gym", "uzh_split_s_togt_gates"])
def test_the_compiled_bodies_are_the_clearance_checks_bodies(name: str) -> None:
    """The optimiser's compiled frame / pole / box distances equal the check's (the same
    bodies, the same formulas), with its bounding-sphere skips."""
    from trackdesigner.core.planning import clearance as C
    from trackdesigner.io.files import load_track

    track = with_effective_start(load_track(Path(DATA_TRACKS, f"{name}.json")))
    geo = race._Geometry(track, CLEAR)
    lo, hi = track.bounds(2.0)
    p = np.random.default_rng(0).uniform(lo, hi, (5000, 3))
    ref = np.full(p.shape[0], np.inf)
    for body in C._track_bodies(track, None, CLEAR, None)[2:]:  # not the ground and walls
        j = np.arange(body.n)
        ref = np.minimum(ref, body.clearance(p[:, None, :], np.zeros((p.shape[0], 1)),
                                             j[None, :]).min(axis=1))
    assert np.isfinite(ref).all()
    assert np.allclose(geo._bodies_min(p), ref, atol=1e-12)


def test_the_rotor_load_is_the_thrust_axis_turning() -> None:
    """|alpha| from snap (with drag) against the thrust axis z_b = f / |f| differentiated
    twice in time along a real plan: alpha = d/dt (z_b x dz_b/dt)."""
    limits = get_vehicle("racer").limits
    plan = plan_trajectory(_square(), timing=TimingSpec(mode="limits"), limits=limits,
                           clearance=CLEAR)
    traj = plan.trajectory
    kq, kl = limits.quadratic_drag_per_m, limits.linear_drag_per_s

    def axis(t: float) -> np.ndarray:
        v, a = traj.evaluate(t, 1), traj.evaluate(t, 2)
        f = a + kq * np.linalg.norm(v) * v + kl * v + np.array([0.0, 0.0, 9.81])
        return f / np.linalg.norm(f)

    h = 1e-4
    seen = 0.0
    for t in np.linspace(0.3, traj.duration_s - 0.3, 25):
        def rate(tc: float) -> np.ndarray:
            return np.cross(axis(tc), (axis(tc + h) - axis(tc - h)) / (2 * h))
        alpha_fd = np.linalg.norm((rate(t + h) - rate(t - h)) / (2 * h))
        X = traj.evaluate_up_to(t, 4)
        n, alpha = race._rotor_load(X[1], X[2], X[3], X[4], kq, kl)
        f = X[2] + kq * np.linalg.norm(X[1]) * X[1] + kl * X[1] + [0.0, 0.0, 9.81]
        assert n == pytest.approx(np.linalg.norm(f), rel=1e-9)
        assert alpha == pytest.approx(alpha_fd, rel=2e-3, abs=1e-2)
        seen = max(seen, alpha)
    assert seen > 1.0  # the plan does turn


@pytest.mark.parametrize("vehicle", ["racer", "cpc"])
def test_the_rotor_penalty_gradient_matches_finite_differences(vehicle: str) -> None:
    """With a mixer that binds (a ten times heavier lever), the whole objective's gradient
    (snap through the banded system, with and without drag) is still exact."""
    from dataclasses import replace

    track = with_effective_start(_square())
    base = get_vehicle(vehicle).limits
    limits = replace(base, mixer_lever_m=10.0 * base.mixer_lever_m)
    opts = race.RaceOptions(pieces=2)
    course = race._Course(track, CLEAR, opts, None)
    obj = race._Objective(course, limits, race._Geometry(track, CLEAR), opts)
    x = race._initial_guess(course, None, limits)
    x[:course.N] -= 0.4  # faster than the limits: the rotors' bounds active
    obj.mu = 10.0
    X = obj.samples(*obj.coefficients(x), 5)
    loads = [race._rotor_penalty(X[1][i, j], X[2][i, j], X[3][i, j], X[4][i, j],
                                 obj.consts, np.zeros((4, 3)), np.zeros((12, 3)))[0]
             for i in range(X.shape[1]) for j in range(X.shape[2])]
    assert sum(p > 0 for p in loads) >= 5  # the rotors' term is in play
    assert _gradient_checked(obj, x, 30, seed=3) == 30


def test_the_race_line_keeps_every_rotor_within_its_range() -> None:
    """A vehicle whose rotors limit its angular acceleration (a heavy lever): planned with the
    mixer, the most and least loaded rotors stay within range; planned on the collective
    thrust alone, the same line asks a rotor for more than it has."""
    from dataclasses import replace

    track = with_effective_start(_square())
    base = get_vehicle("racer").limits
    limits = replace(base, mixer_lever_m=25.0 * base.mixer_lever_m)
    opts = race.RaceOptions(pieces=1)
    blind = race.optimise_race_line(track, replace(limits, mixer_lever_m=0.0), CLEAR, opts)
    assert np.isnan(blind.rotor_peak_fraction)
    peak_blind, _ = race.rotor_loads(blind.trajectory, limits)
    aware = race.optimise_race_line(track, limits, CLEAR, opts)
    bottom = limits.min_thrust_mps2 / limits.max_thrust_mps2
    assert peak_blind > 1.02, peak_blind
    assert aware.rotor_peak_fraction <= 1.0 and aware.rotor_floor_fraction >= bottom
    assert aware.lap_time_s > blind.lap_time_s  # the rotors cost time
    assert check_feasibility(aware.trajectory, limits, track=track, clearance=CLEAR).feasible


def test_the_crossing_speed_gradient_matches_finite_differences() -> None:
    """Durations five times the initial guess in a later penalty round: every gate is crossed
    slower than CROSSING_SPEED_MPS along its axis, and the crossing term's gradient is still
    exact."""
    obj, x = _objective(_square(), 2, seed=5)
    obj.mu = 10.0 * race.MU_START  # the speed term holds from the second round on
    x[:obj.course.N] += np.log(5.0)
    T, coef = obj.coefficients(x)
    v = np.einsum("rl,rla->ra", race._end_rows(T[obj._cross_pieces], 1),
                  coef[obj._cross_pieces])
    along = np.sum(v * obj._cross_normals, axis=1)
    assert np.all(along < race.CROSSING_SPEED_MPS), along  # the term is in play
    assert _gradient_checked(obj, x, 30, seed=9) == 30
