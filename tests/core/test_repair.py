"""The clearance repair: half-spaces and pieces added to the QP until the path is clear."""

from __future__ import annotations

import numpy as np
import pytest

from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.planning.clearance import ClearanceConfig, check_clearance
from trackdesigner.core.planning.feasibility import ViolationKind
from trackdesigner.core.planning.minsnap import HalfSpaces, MinSnapPlanner, PlannerOptions
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.planning.repair import repaired_solve
from trackdesigner.core.track.model import Box, Gate, StartPose, Track, with_effective_start
from trackdesigner.core.vehicle.params import get_vehicle
from trackdesigner.io.files import load_track


def _gate(name: str, x: float, y: float, z: float) -> Gate:
    return Gate(name=name, position=(x, y, z), width_m=1.0, height_m=1.0)


def _boxed_track() -> Track:
    """Two gates in a line with a box squarely between them: the straight path hits it."""
    return Track(name="boxed", gates=(_gate("A", 5.0, 0.0, 2.0), _gate("B", 15.0, 0.0, 2.0)),
                 start=StartPose(position=(0.0, 0.0, 2.0)),
                 obstacles=(Box(center=(10.0, 0.0, 2.0), size=(1.0, 1.0, 1.0)),))


def test_one_piece_per_segment_is_the_plain_solve() -> None:
    track = with_effective_start(_boxed_track())
    planner = MinSnapPlanner()
    T = np.array([2.0, 2.0])
    plain = planner.solve(track, T)
    same = planner.well_posed().solve(track, T, pieces=(1, 1))
    assert np.allclose(same.trajectory.coefficients,
                       planner.well_posed().solve(track, T).trajectory.coefficients)
    assert plain.trajectory.pieces is None


def test_pieces_keep_the_gates_and_the_continuity() -> None:
    track = with_effective_start(_boxed_track())
    planner = MinSnapPlanner().well_posed()
    T = np.array([2.0, 3.0])
    sol = planner.solve(track, T, pieces=(2, 3))
    traj = sol.trajectory
    assert traj.n_segments == 5 and traj.pieces == (2, 3)
    assert np.allclose(traj.gate_times_s, [2.0, 5.0])
    assert np.allclose(traj.evaluate(traj.gate_times_s), [[5, 0, 2], [15, 0, 2]], atol=1e-9)
    assert list(traj.segment_of_piece) == [0, 0, 1, 1, 1]
    left, right = traj.segment_boundary_values(2)
    assert np.allclose(left[1:], right[:-1], atol=1e-7)  # position, velocity, acceleration
    with pytest.raises(InvalidOptionError):
        planner.solve(track, T, pieces=(2,))


def test_half_spaces_hold_in_the_solution() -> None:
    track = with_effective_start(_boxed_track())
    planner = MinSnapPlanner()
    T = np.array([2.0, 2.0])
    rows = HalfSpaces(np.array([1]), np.array([0.5]), np.array([[0.0, 0.0, 1.0]]),
                      np.array([3.5]))  # z >= 3.5 half-way from A to B
    sol = planner.solve(track, T, rows=rows)
    assert sol.method == "rows"
    assert sol.trajectory.evaluate(3.0)[2] >= 3.5 - 1e-6
    assert planner.solve(track, T).trajectory.evaluate(3.0)[2] == pytest.approx(2.0, abs=1e-6)


def test_a_box_between_two_gates_is_flown_around() -> None:
    track = with_effective_start(_boxed_track())
    planner = MinSnapPlanner()
    T = np.array([2.0, 2.0])
    config = ClearanceConfig()
    before = check_clearance(track, planner.solve(track, T).trajectory, config)
    assert [v.kind for v in before] == [ViolationKind.OBSTACLE]
    res = repaired_solve(planner.solve, planner.well_posed().solve, track, T, config)
    assert res.violations == ()
    assert check_clearance(track, res.solution.trajectory, config) == []
    assert res.rounds > 1 and res.rows.size > 0


def test_the_pipeline_repairs_by_default_and_not_when_asked() -> None:
    track = _boxed_track()
    limits = get_vehicle("racer").limits
    fixed = plan_trajectory(track, PlannerOptions(), TimingSpec(speed_mps=5.0), limits=limits)
    assert fixed.feasibility is not None and fixed.feasibility.flyable
    raw = plan_trajectory(track, PlannerOptions(), TimingSpec(speed_mps=5.0), limits=limits,
                          repair=False)
    assert raw.feasibility is not None and not raw.feasibility.flyable


@pytest.mark.parametrize("name", ["alphapilot_2019_final_challenge", "uzh_split_s_togt_gates"])
def test_published_tracks_that_clip_frames_or_dive_are_repaired(name: str) -> None:
    from pathlib import Path

    import trackdesigner
    path = Path(trackdesigner.__file__).parent / "data" / "tracks" / f"{name}.json"
    track = load_track(path)
    vehicle = {"alphapilot": "racer", "uzh": "cpc"}[name.split("_")[0]]
    from trackdesigner.app.flight import FlightSpec, clearance_for, plan_flight
    spec = FlightSpec(vehicle=vehicle)
    raw = plan_trajectory(track, spec.planner_options(get_vehicle(vehicle).limits),
                          spec.timing(), limits=get_vehicle(vehicle).limits,
                          clearance=clearance_for(get_vehicle(vehicle)), repair=False)
    assert raw.feasibility is not None and not raw.feasibility.flyable
    plan = plan_flight(track, spec, max_flight_s=None)
    assert plan.feasibility is not None and plan.feasibility.feasible
