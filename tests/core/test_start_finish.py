"""Start and finish (issue 12): a track without a start pose is flown from rest a short way
before gate 1, so the referee counts the first passage; with the planner option ``hover`` the
trajectory brakes after the last passage to a hover at rest; a run stops at its finish."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from trackdesigner.app.flight import FlightSpec, new_simulation, plan_flight
from trackdesigner.core.control.lqr import LQRController
from trackdesigner.core.planning.minsnap import (
    HOVER_MIN_M,
    HOVER_SIZES,
    MinSnapPlanner,
    PlannerOptions,
    hover_point,
)
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.planning.timing import (
    constant_speed_durations,
    duration_derivatives,
    optimize_durations,
)
from trackdesigner.core.sim.referee import RaceConfig, Referee
from trackdesigner.core.sim.simulation import SimConfig, Simulation, Termination, initial_state
from trackdesigner.core.track.model import (
    EFFECTIVE_START_MIN_M,
    EFFECTIVE_START_MIN_Z_M,
    EFFECTIVE_START_SIZES,
    Gate,
    StartPose,
    Track,
    effective_start,
)
from trackdesigner.core.vehicle import dynamics as dyn
from trackdesigner.core.vehicle.params import get_vehicle
from trackdesigner.io.builtin import default_track
from trackdesigner.io.files import load_track

DATA = Path(__file__).resolve().parents[1] / "data"
DRONE_RADIUS_M = RaceConfig().drone_radius_m


def five_gate_loop() -> Track:
    return load_track(DATA / "five-gate-loop.json")


def builtin_without_start() -> Track:
    return dataclasses.replace(default_track(), start=None)


def local(gate: Gate, p: np.ndarray) -> np.ndarray:
    return gate.rotation.T @ (np.asarray(p) - gate.center)


@pytest.mark.parametrize("make", [five_gate_loop, builtin_without_start])
def test_the_effective_start_is_at_rest_behind_gate_1_and_above_the_ground(make) -> None:
    track = make()
    assert track.start is None
    start = effective_start(track)
    gate = track.gates[track.passages[0]]
    x, y, z = local(gate, start.position)
    d = max(EFFECTIVE_START_MIN_M, EFFECTIVE_START_SIZES * max(gate.width_m, gate.height_m))
    assert x < 0 and x == pytest.approx(-d, abs=1e-9)  # on the axis, behind the plane
    assert abs(y) < 1e-9 and abs(z) < 1e-9
    assert start.position[2] >= max(EFFECTIVE_START_MIN_Z_M, DRONE_RADIUS_M)
    assert np.cos(start.yaw_rad) * gate.axis[0] + np.sin(start.yaw_rad) * gate.axis[1] > 0


def test_a_given_start_wins_and_a_low_gate_lifts_the_start_above_the_ground() -> None:
    track = default_track()
    assert effective_start(track) is track.start
    pitched = Gate((0.0, 0.0, 0.6), quaternion_wxyz=(np.cos(-0.3), 0.0, np.sin(-0.3), 0.0))
    low = Track("low", (pitched, Gate((10.0, 0.0, 2.0))))  # its axis climbs: behind is lower
    assert effective_start(low).position[2] >= EFFECTIVE_START_MIN_Z_M


def test_a_sphere_waypoint_is_approached_from_the_next_gate_s_opposite_side() -> None:
    track = Track("spheres", (Gate((0.0, 0.0, 2.0), shape="sphere", radius_m=0.5),
                              Gate((0.0, 10.0, 2.0), shape="sphere", radius_m=0.5)))
    p = np.array(effective_start(track).position)
    assert p == pytest.approx([0.0, -3.0, 2.0])  # 3 x its 1 m diameter behind, away from gate 2
    assert effective_start(track).yaw_rad == pytest.approx(np.pi / 2)


@pytest.mark.parametrize("make", [five_gate_loop, builtin_without_start])
def test_the_plan_starts_at_rest_at_the_effective_start(make) -> None:
    track = make()
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=4.0)).trajectory
    p, v, a = traj.evaluate_up_to(0.0, 2)
    assert p == pytest.approx(effective_start(track).position, abs=1e-9)
    assert np.linalg.norm(v) < 1e-9 and np.linalg.norm(a) < 1e-9
    assert traj.gate_times_s.size == len(track.passages)
    assert traj.n_segments == len(track.passages)  # the start's segment, then one per gap
    centres = track.gate_centres[track.passage_array]
    assert np.allclose(traj.evaluate(traj.gate_times_s), centres, atol=1e-8)
    # The planner on the track and those durations (the designer's preview) gives the same.
    again = MinSnapPlanner().solve(track, traj.durations_s).trajectory
    assert np.allclose(again.coefficients, traj.coefficients, rtol=1e-9, atol=1e-9)
    # Fewer durations: the track as given, free at its first gate (the old problem).
    free = MinSnapPlanner().solve(track, traj.durations_s[1:]).trajectory
    assert free.evaluate(0.0) == pytest.approx(centres[0])


@pytest.mark.parametrize("degree", [5, 7])
@pytest.mark.parametrize("make", [five_gate_loop, builtin_without_start, default_track])
def test_with_hover_the_plan_brakes_to_rest_past_the_last_gate(make, degree: int) -> None:
    track = make()
    speed = 4.0
    options = PlannerOptions(degree=degree, hover=True)
    traj = plan_trajectory(track, options, TimingSpec(speed_mps=speed)).trajectory
    n_passages = len(track.passages)
    assert traj.gate_times_s.size == n_passages  # the hover is not a passage
    assert traj.n_segments == n_passages + 1  # start (given or effective), gaps, the braking
    end = traj.evaluate_up_to(traj.duration_s, traj.degree)
    hover = hover_point(track)
    assert end[0] == pytest.approx(hover, abs=1e-9)
    k = (degree - 1) // 2  # every derivative the segment's ends carry: at rest
    assert np.abs(end[1:k + 1]).max() < 1e-9
    start = traj.evaluate_up_to(0.0, 2)
    assert start[0] == pytest.approx(effective_start(track).position, abs=1e-9)
    assert np.abs(start[1:]).max() < 1e-9
    last = track.gates[track.passages[-1]]
    x, y, z = local(last, hover)
    d_end = max(HOVER_MIN_M, HOVER_SIZES * max(last.width_m, last.height_m))
    assert x == pytest.approx(d_end) and abs(y) < 1e-9 and abs(z) < 1e-9
    assert hover[2] >= max(EFFECTIVE_START_MIN_Z_M, DRONE_RADIUS_M)
    # Constant speed: the braking takes 2 d_end / v (a uniform deceleration from v).
    assert traj.durations_s[-1] == pytest.approx(2 * d_end / speed)
    # The passages are kept: the trajectory goes through every gate centre along its axis.
    vel = traj.evaluate(traj.gate_times_s, 1)
    axes = track.gate_rotations[track.passage_array][:, :, 0]
    assert np.all(np.einsum("ij,ij->i", vel, axes) > 0)
    assert np.allclose(traj.evaluate(traj.gate_times_s), track.gate_centres[track.passage_array],
                       atol=1e-8)


def test_with_hover_the_durations_follow_the_segments() -> None:
    track = default_track()
    T = constant_speed_durations(track, 5.0, hover=True)
    assert T.size == constant_speed_durations(track, 5.0).size + 1
    planner = MinSnapPlanner(PlannerOptions(hover=True, yaw="zero"))
    sol = planner.solve(track, T)
    assert sol.trajectory.n_segments == T.size
    with pytest.raises(Exception, match="durations"):
        planner.solve(track, T[:-1])


def test_with_hover_the_duration_derivatives_are_exact() -> None:
    track = dataclasses.replace(five_gate_loop(), laps=1)
    planner = MinSnapPlanner(PlannerOptions(hover=True, yaw="zero"))
    start = dataclasses.replace(track, start=effective_start(track))
    T = constant_speed_durations(start, 4.0, hover=True)
    sol = planner.solve(track, T)  # the track without its start: solved from the effective one
    grad, _ = duration_derivatives(planner, track, sol)
    eps = 1e-6
    for i in (0, T.size - 2, T.size - 1):
        e = np.zeros_like(T)
        e[i] = eps * T[i]
        fd = (planner.solve(track, T + e).cost - planner.solve(track, T - e).cost) / (2 * e[i])
        assert fd == pytest.approx(grad[i], rel=1e-5, abs=1e-8 * np.abs(grad).max())


def test_with_hover_the_optimised_and_the_within_limits_timings_plan_it() -> None:
    track = default_track()
    planner = MinSnapPlanner(PlannerOptions(hover=True, yaw="zero"))
    res = optimize_durations(planner, track, lap_time_s=45.0)
    assert res.durations_s.size == len(track.passages) + 1
    assert res.lap_time_s == pytest.approx(45.0)
    racer = get_vehicle("racer").limits
    plan = plan_trajectory(track, PlannerOptions(hover=True), TimingSpec(mode="limits"),
                           limits=racer)
    assert plan.feasibility is not None and plan.feasibility.feasible
    v, a = plan.trajectory.evaluate_up_to(plan.trajectory.duration_s, 2)[1:]
    assert np.linalg.norm(v) < 1e-9 and np.linalg.norm(a) < 1e-9


def test_the_simulation_starts_hovering_at_the_effective_start() -> None:
    track, vehicle = five_gate_loop(), get_vehicle("racer")
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=4.0)).trajectory
    x = initial_state(track, traj, vehicle)
    assert x[:3] == pytest.approx(effective_start(track).position)
    assert np.linalg.norm(x[dyn.VEL:dyn.VEL + 3]) == 0.0
    # A trajectory from elsewhere (free at gate 1): the drone starts on it, as before.
    free = MinSnapPlanner().solve(track, traj.durations_s[1:]).trajectory
    y = initial_state(track, free, vehicle)
    assert y[:3] == pytest.approx(track.gate_centres[0])


@pytest.mark.parametrize("hover", [False, True])
def test_the_lqr_flies_the_five_gate_loop_at_4mps_to_the_finish(hover: bool) -> None:
    """Was CRASHED (out_of_bounds) with 10/15: starting in gate 1's plane, its first passage
    was never counted, so the run never finished and flew on out of the volume."""
    spec = FlightSpec(controller="lqr", speed_mps=4.0, timing_mode="speed",
                      planner=PlannerOptions(hover=hover))
    plan = plan_flight(five_gate_loop(), spec)
    res = new_simulation(plan).run()
    assert res.termination is Termination.FINISHED, (res.crash_reason, res.gates_passed)
    assert res.gates_passed == res.gates_total == 15
    assert len(res.lap_times_s) == 3
    assert res.metrics["outcome"] == "finished"


def test_the_lqr_still_flies_the_builtin_track_to_the_finish() -> None:
    spec = FlightSpec(controller="lqr")  # the CLI's default timing: within the limits
    res = new_simulation(plan_flight(default_track(), spec)).run()
    assert res.termination is Termination.FINISHED
    assert res.gates_passed == res.gates_total == 15


def test_a_flight_past_its_last_gate_ends_finished_not_out_of_bounds() -> None:
    """Without the hover the reference flies on at speed after the last gate: the run stops
    at the finish (and the referee's result is final), however long the time limit."""
    track = dataclasses.replace(five_gate_loop(), laps=1)
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=4.0)).trajectory
    vehicle = get_vehicle("racer")
    sim = Simulation(track, traj, vehicle, LQRController(vehicle),
                     SimConfig(duration_s=traj.duration_s + 60.0, log=False))
    res = sim.run()
    assert res.termination is Termination.FINISHED and res.gates_passed == 5
    assert res.times_s[-1] < traj.duration_s + 1.0  # stopped at the finish, not at the limit
    # The referee freezes at the finish: a path leaving the volume afterwards changes nothing.
    ref = sim.referee
    far = np.array([[0.0, 0.0, 2.0], [1e4, 0.0, 2.0]])
    ref.update(far, np.array([100.0, 101.0]))
    assert ref.finished and not ref.crashed and ref.crash_reason is None


def test_a_single_gate_without_start_is_planned_from_its_effective_start() -> None:
    track = Track("one", (Gate((0.0, 0.0, 1.0)),))
    traj = plan_trajectory(track, PlannerOptions(hover=True),
                           TimingSpec(speed_mps=3.0)).trajectory
    assert traj.n_segments == 2 and traj.gate_times_s.size == 1
    ref = Referee(track, RaceConfig())
    t = np.linspace(0.0, traj.duration_s, 400)
    ref.update(traj.evaluate(t), t)
    assert ref.finished


def test_start_pose_keeps_precedence_in_the_planner() -> None:
    track = dataclasses.replace(five_gate_loop(), start=StartPose((-7.0, -5.0, 1.0), 1.0))
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=4.0)).trajectory
    assert traj.evaluate(0.0) == pytest.approx([-7.0, -5.0, 1.0])
