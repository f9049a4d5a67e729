"""The fixed-time planner: constraints hold exactly, and the cost is the true optimum."""

from __future__ import annotations

import dataclasses

import numpy as np
import osqp
import pytest
import scipy.linalg
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from trackdesigner.core.errors import InvalidOptionError, PlanningError
from trackdesigner.core.planning.minsnap import MinSnapPlanner, PlannerOptions
from trackdesigner.core.planning.timing import constant_speed_durations
from trackdesigner.core.track.model import Gate, StartPose, Track

from .helpers import curve_track, dense_kkt_cost, random_track, reference_qp


def check_constraints(track: Track, planner: MinSnapPlanner, durations: np.ndarray) -> None:
    """Gate passage, direction, positive speed and continuity of one solve."""
    sol = planner.solve(track, durations)
    traj = sol.trajectory
    opts = planner.options
    gates = [track.gates[i] for i in track.passages]
    pos = traj.evaluate(traj.gate_times_s)
    vel = traj.evaluate(traj.gate_times_s, 1)
    for g, p, v in zip(gates, pos, vel, strict=True):
        offset = g.rotation.T @ (p - g.center)
        if opts.within_opening:
            assert abs(offset[0]) < 1e-6
            assert abs(offset[1]) <= 0.5 * opts.opening_fraction * g.width_m + 1e-6
            assert abs(offset[2]) <= 0.5 * opts.opening_fraction * g.height_m + 1e-6
        else:
            assert np.abs(offset).max() < 1e-9 * max(1.0, np.abs(g.center).max())
        speed = float(v @ g.axis)
        assert speed >= opts.min_gate_speed_mps * (1 - 1e-6)
        angle = np.arctan2(np.linalg.norm(np.cross(v, g.axis)), speed)
        assert angle < 1e-6
    if track.start is not None:
        d0 = traj.evaluate_up_to(0.0, opts.continuity)  # at rest: derivatives 1..c vanish
        assert np.allclose(d0[0], track.start.position, atol=1e-9)
        assert np.abs(d0[1:]).max() < 1e-9
    starts, ends = traj.segment_boundary_values(opts.continuity)
    if traj.n_segments > 1:
        scale = 1.0 + np.abs(starts[1:]).max(axis=(0, 2), keepdims=True)
        assert np.all(np.abs(starts[1:] - ends[:-1]) / scale < 1e-8)


@pytest.mark.parametrize("degree,continuity,minimize", [
    (d, c, r) for d, c in [(3, 1), (5, 1), (5, 2), (7, 2), (7, 3), (9, 3), (9, 4)]
    for r in (2, 3, 4) if r < d])
@pytest.mark.parametrize("start", [False, True])
def test_constraints_hold_for_every_degree(degree: int, continuity: int, minimize: int,
                                           start: bool) -> None:
    track = curve_track(7, start=start, closed=True, laps=2)
    planner = MinSnapPlanner(PlannerOptions(degree=degree, continuity=continuity,
                                            minimize=minimize))
    check_constraints(track, planner, constant_speed_durations(track, 6.0))


def test_within_opening_stays_in_the_opening_and_costs_less() -> None:
    track = curve_track(9, radius=12.0, start=True)
    T = constant_speed_durations(track, 7.0)
    exact = MinSnapPlanner().solve(track, T)
    relaxed_planner = MinSnapPlanner(PlannerOptions(within_opening=True, opening_fraction=0.8))
    relaxed = relaxed_planner.solve(track, T)
    assert relaxed.method == "osqp"
    assert relaxed.cost < exact.cost
    check_constraints(track, relaxed_planner, T)  # the warm (active-set) re-solve too


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("degree,minimize,continuity", [(5, 4, 2), (7, 4, 3), (7, 3, 2),
                                                        (5, 3, 2)])
def test_cost_equals_independent_dense_kkt(seed: int, degree: int, minimize: int,
                                           continuity: int) -> None:
    rng = np.random.default_rng(seed)
    track = random_track(rng, 4, start=bool(seed % 2))
    T = rng.uniform(0.5, 3.0, size=len(track.passages) - 1 + int(track.start is not None))
    planner = MinSnapPlanner(PlannerOptions(degree=degree, minimize=minimize,
                                            continuity=continuity, min_gate_speed_mps=1e-3))
    sol = planner.solve(track, T, speed_bounds=False)
    H, A, b, _ = reference_qp(track, T, degree=degree, minimize=minimize, continuity=continuity)
    ref, x = dense_kkt_cost(H, A, b)
    assert sol.cost == pytest.approx(ref, rel=1e-6, abs=1e-9)
    # Moving the optimum along the constraints' null space never lowers the cost.
    N = scipy.linalg.null_space(A)
    for _ in range(5):
        dx = N @ rng.normal(size=N.shape[1])
        for eps in (1e-3, 1e-1):
            y = x + eps * dx / np.linalg.norm(dx) * np.linalg.norm(x)
            assert y @ H @ y >= ref * (1 - 1e-9) - 1e-9


@pytest.mark.parametrize("n,start,method", [(4, False, "banded"), (6, True, "banded"),
                                            (9, False, "banded"), (5, False, "osqp"),
                                            (5, True, "osqp")])
def test_cost_equals_osqp_on_the_paper_formulation(n: int, start: bool, method: str) -> None:
    """Both paths (direct banded solve; OSQP when a speed bound is active) against OSQP on the
    paper's full-coefficient QP with the same speed bound."""
    track = curve_track(n, radius=15.0, start=start)
    T = constant_speed_durations(track, 8.0)
    sol = MinSnapPlanner().solve(track, T)
    assert sol.method == method
    H, A, b, speed_rows = reference_qp(track, T)
    # Variables in normalised time (c_j = chat_j / T^j) so OSQP converges; same QP.
    D = np.concatenate([np.tile(t ** -np.arange(6.0), 3) for t in T])
    H, A = D[:, None] * H * D[None, :], A * D[None, :]
    speed_rows = [r * D for r in speed_rows]
    G = np.vstack([A, np.array(speed_rows)])
    lo = np.concatenate([b, np.full(len(speed_rows), 0.1)])
    hi = np.concatenate([b, np.full(len(speed_rows), np.inf)])
    solver = osqp.OSQP()
    solver.setup(sp.csc_matrix(2 * H), np.zeros(H.shape[0]), sp.csc_matrix(G), lo, hi,
                 verbose=False, eps_abs=1e-5, eps_rel=1e-5, max_iter=100_000, polishing=True,
                 delta=1e-10, polish_refine_iter=20)
    res = solver.solve(raise_error=False)
    assert res.info.status == "solved" and res.info.status_polish == 1  # exact on its active set
    assert sol.cost == pytest.approx(float(res.x @ H @ res.x), rel=1e-6)


def test_speed_bound_activates_osqp_and_holds() -> None:
    track = curve_track(6, radius=10.0)
    T = constant_speed_durations(track, 5.0)
    loose = MinSnapPlanner().solve(track, T)
    speeds = np.einsum("ij,ij->i", loose.trajectory.evaluate(loose.trajectory.gate_times_s, 1),
                       np.array([track.gates[i].axis for i in track.passages]))
    bound = float(np.sort(speeds)[len(speeds) // 2]) * 1.2
    planner = MinSnapPlanner(PlannerOptions(min_gate_speed_mps=bound))
    tight = planner.solve(track, T)
    assert tight.method == "osqp"
    assert tight.active_bounds.size > 0
    assert tight.cost > loose.cost
    check_constraints(track, planner, T)


@pytest.mark.parametrize("duration", [0.02, 0.1, 1.0, 10.0, 100.0])
def test_robust_over_durations(duration: float) -> None:
    track = curve_track(6, radius=0.5 * duration * 5.0, start=True)
    T = np.full(len(track.passages), duration)
    check_constraints(track, MinSnapPlanner(), T)


@pytest.mark.parametrize("spacing_m", [0.1, 1.0, 100.0, 1000.0])
def test_robust_over_gate_spacing(spacing_m: float) -> None:
    n = 8
    track = curve_track(n, radius=spacing_m * n / (2 * np.pi))
    T = constant_speed_durations(track, max(1.0, spacing_m / 10.0))
    check_constraints(track, MinSnapPlanner(), np.clip(T, 0.02, 100.0))


@pytest.mark.parametrize("n", [2, 3, 50, 1000])
def test_robust_over_gate_count(n: int) -> None:
    track = curve_track(n, radius=max(5.0, 10.0 * n / (2 * np.pi)))
    check_constraints(track, MinSnapPlanner(), constant_speed_durations(track, 8.0))


def test_two_gates_degree5_snap_is_unique_and_deterministic() -> None:
    track = curve_track(2, radius=5.0)
    T = np.array([2.0])
    a = MinSnapPlanner().solve(track, T)
    b = MinSnapPlanner().solve(track, T)
    assert np.array_equal(a.trajectory.coefficients, b.trajectory.coefficients)
    check_constraints(track, MinSnapPlanner(), T)


def test_course_passing_the_same_gate_again() -> None:
    g = curve_track(4, radius=10.0).gates
    track = Track("figure", (g[0], g[1], g[2], g[0], g[3], g[2]))
    check_constraints(track, MinSnapPlanner(), constant_speed_durations(track, 6.0))


def test_coincident_consecutive_gates_are_refused() -> None:
    g = curve_track(3).gates
    track = Track("dup", (g[0], g[1], dataclasses.replace(g[1], name="again"), g[2]))
    with pytest.raises(PlanningError, match="coincide"):
        constant_speed_durations(track, 5.0)


@pytest.mark.parametrize("bad", [np.array([1.0, 2.0]), np.array([1.0, 0.0, 1.0, 1.0, 1.0]),
                                 np.array([1.0, np.nan, 1.0, 1.0, 1.0]),
                                 np.array([1e-4, 1.0, 1.0, 1.0, 1.0])])
def test_bad_durations_are_refused(bad: np.ndarray) -> None:
    track = curve_track(6)
    with pytest.raises((PlanningError, InvalidOptionError)):
        MinSnapPlanner().solve(track, bad)


def test_single_gate_without_start_is_refused() -> None:
    track = Track("one", (Gate((0.0, 0.0, 1.0)),))
    with pytest.raises(PlanningError, match="at least two points"):
        MinSnapPlanner().solve(track, np.zeros(0))


@pytest.mark.parametrize("kwargs", [{"degree": 6}, {"degree": 11}, {"minimize": 5},
                                    {"continuity": 3}, {"continuity": 0},
                                    {"opening_fraction": 1.5}, {"min_gate_speed_mps": 0.0},
                                    {"minimize": "crackle"}, {"yaw": "sideways"}])
def test_bad_options_are_refused(kwargs: dict) -> None:
    with pytest.raises(InvalidOptionError):
        PlannerOptions(**kwargs)


def test_warm_resolve_after_moving_a_gate_matches_cold() -> None:
    track = curve_track(10, radius=15.0, start=True)
    opts = PlannerOptions(within_opening=True, yaw="zero")
    planner = MinSnapPlanner(opts)
    planner.solve(track, constant_speed_durations(track, 8.0))
    g = list(track.gates)
    methods = []
    for step in range(6):  # a drag: small moves of one gate
        g[4] = dataclasses.replace(g[4], position=(g[4].position[0] + 0.02,
                                                   *g[4].position[1:]))
        moved = dataclasses.replace(track, gates=tuple(g))
        T = constant_speed_durations(moved, 8.0)
        warm = planner.solve(moved, T)
        cold = MinSnapPlanner(opts).solve(moved, T)
        assert cold.method == "osqp", step
        assert warm.cost == pytest.approx(cold.cost, rel=1e-9)
        assert np.allclose(warm.trajectory.coefficients, cold.trajectory.coefficients,
                           atol=1e-6)
        methods.append(warm.method)
    assert "active-set" in methods
    # A move that changes which bounds are active falls back to OSQP and is still exact.
    g[4] = dataclasses.replace(g[4], position=(g[4].position[0], g[4].position[1] + 3.0,
                                               g[4].position[2] - 2.0))
    far = dataclasses.replace(track, gates=tuple(g))
    T = constant_speed_durations(far, 8.0)
    warm = planner.solve(far, T)
    cold = MinSnapPlanner(opts).solve(far, T)
    assert warm.method == "osqp"
    assert warm.cost == pytest.approx(cold.cost, rel=1e-9)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 12), start=st.booleans(),
       within=st.booleans())
def test_random_tracks_meet_every_constraint(seed: int, n: int, start: bool,
                                             within: bool) -> None:
    rng = np.random.default_rng(seed)
    track = random_track(rng, n, start=start, step_m=float(rng.uniform(1.0, 30.0)))
    planner = MinSnapPlanner(PlannerOptions(within_opening=within))
    check_constraints(track, planner, constant_speed_durations(track, float(rng.uniform(2, 12))))


def test_an_unverified_osqp_answer_still_meets_every_bound() -> None:
    """A case Hypothesis found: no active set passes the KKT check, and OSQP's answer crossed
    the opening's bound by 4e-6 m; the polish holds the overstepped bound and re-solves."""
    gates = (Gate((-9.361591942109815, -32.76972592623358, 9.068056945214293),
                  (0.590584649147578, -0.14622552097051955, 0.23905631744567307,
                   0.7567562000389862), 1.5534663234187518, 1.7026345196746788),
             Gate((-6.7388021970832455, -10.73446757196724, 0.11974544144015731),
                  (0.7136806914821071, 0.07409450029810388, 0.19322298139637253,
                   0.6692045689409875), 1.1009120834768393, 1.0450068386469311))
    track = Track(name="found", gates=gates)
    planner = MinSnapPlanner(PlannerOptions(within_opening=True))
    check_constraints(track, planner, np.array([6.406050792777296]))


def test_a_sphere_waypoint_is_passed_at_its_centre_in_any_direction() -> None:
    """A waypoint (shape sphere) has no axis: the velocity there is free, not along +x."""
    gates = (Gate((5.0, 0.0, 2.0), quaternion_wxyz=(0.7071068, 0.0, 0.0, 0.7071068)),
             Gate((5.0, 5.0, 2.0), shape="sphere", radius_m=0.3),
             Gate((0.0, 5.0, 2.0), quaternion_wxyz=(0.0, 0.0, 0.0, 1.0)))
    track = Track(name="corner", gates=gates, start=StartPose((0.0, 0.0, 2.0)))
    planner = MinSnapPlanner()
    sol = planner.solve(track, constant_speed_durations(track, 3.0))
    traj = sol.trajectory
    p = traj.evaluate(traj.gate_times_s)
    v = traj.evaluate(traj.gate_times_s, 1)
    np.testing.assert_allclose(p[1], gates[1].position, atol=1e-9)
    # the corner is taken diagonally: the velocity has both x and y, and it is not along the
    # sphere's own (unused) +x axis
    assert abs(v[1][0]) > 0.1 and abs(v[1][1]) > 0.1
    assert np.linalg.norm(np.cross(v[1], gates[1].axis)) > 0.1
    # the other gates keep their direction constraint
    for i in (0, 2):
        assert np.linalg.norm(np.cross(v[i], gates[i].axis)) < 1e-6 * np.linalg.norm(v[i])
