"""The guide through clutter: a free path on an occupancy grid, and the repair that follows it
to a waypoint on the other storey of a two-storey arena."""

from __future__ import annotations

import itertools

import numpy as np

from trackdesigner.core.planning.clearance import ClearanceConfig, check_clearance, static_clearance
from trackdesigner.core.planning.guide import guide_path, occupancy
from trackdesigner.core.planning.minsnap import MinSnapPlanner, PlannerOptions
from trackdesigner.core.planning.repair import repaired_solve
from trackdesigner.core.track.model import Arena, Box, Gate, StartPose, Track, with_effective_start

CFG = ClearanceConfig(drone_radius_m=0.1, margin_m=0.05)


def _two_storeys() -> Track:
    """A 10 x 6 m arena, 4 m high, with a floor at z = 2 that has one 1.5 m hole at x = 8:
    the start below the floor at x = 1, the waypoint above it at x = 1."""
    slab = Box(center=(3.25, 0.0, 2.0), size=(6.5, 6.0, 0.1))  # x 0 .. 6.5
    far = Box(center=(9.25, 0.0, 2.0), size=(1.5, 6.0, 0.1))  # x 8.5 .. 10: the hole x 6.5-8.5
    up = Gate(position=(1.0, 0.0, 3.0), name="Up", shape="sphere", radius_m=0.3)
    return Track("storeys", (up,), start=StartPose(position=(1.0, 0.0, 1.0)),
                 obstacles=(slab, far), arena=Arena((0.0, -3.0, 0.0), (10.0, 3.0, 4.0)))


def test_the_grid_marks_the_floor_and_the_guide_goes_through_the_hole() -> None:
    track = _two_storeys()
    grid = occupancy(track, CFG, 0.2)
    assert not grid.is_free(np.array([[3.0, 0.0, 2.0]]))[0]  # in the floor
    assert grid.is_free(np.array([[7.5, 0.0, 2.0]]))[0]  # in the hole
    path = guide_path(grid, np.array([1.0, 0.0, 1.0]), np.array([1.0, 0.0, 3.0]))
    assert path is not None
    assert np.allclose(path[0], [1.0, 0.0, 1.0]) and np.allclose(path[-1], [1.0, 0.0, 3.0])
    # It climbs through the hole, and every point along it keeps the clearance.
    crossing = path[np.argmin(np.abs(path[:, 2] - 2.0))]
    dense = np.concatenate([np.linspace(a, b, 50) for a, b in itertools.pairwise(path)])
    assert np.any((dense[:, 0] > 6.5) & (dense[:, 0] < 8.5) & (np.abs(dense[:, 2] - 2.0) < 0.1))
    assert static_clearance(track, dense[5:-5], CFG).min() > 0.1
    assert crossing is not None


def test_no_guide_where_no_free_path_exists() -> None:
    track = _two_storeys()
    closed = Track("closed", track.gates, start=track.start, arena=track.arena,
                   obstacles=(Box(center=(5.0, 0.0, 2.0), size=(10.0, 6.0, 0.1)),))
    grid = occupancy(closed, CFG, 0.2)
    assert guide_path(grid, np.array([1.0, 0.0, 1.0]), np.array([1.0, 0.0, 3.0])) is None


def test_the_repair_follows_the_guide_to_the_other_storey() -> None:
    course = with_effective_start(_two_storeys())
    planner = MinSnapPlanner(PlannerOptions(yaw="zero")).for_track(course)
    T = np.array([8.0])
    plain = planner.solve(course, T)
    assert check_clearance(course, plain.trajectory, CFG)  # straight up through the floor
    bent = repaired_solve(planner.solve, planner.well_posed().solve, course, T, CFG)
    grid = occupancy(course, CFG, CFG.required_m + CFG.margin_m)
    guided = repaired_solve(planner.solve, planner.well_posed().solve, course, T, CFG,
                            grid=lambda: grid)
    assert guided.violations == ()
    assert len(guided.violations) <= len(bent.violations)
    p = guided.solution.trajectory.evaluate(np.linspace(0.0, 8.0, 400))
    through = p[np.abs(p[:, 2] - 2.0) < 0.1]
    assert through.size and np.all((through[:, 0] > 6.5) & (through[:, 0] < 8.5))
