"""Vehicle-aware yaw and the well-posed cost for sphere waypoints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import trackdesigner
from trackdesigner.app.flight import FlightSpec
from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.planning.minsnap import MinSnapPlanner, PlannerOptions
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.planning.yaw import resolve_yaw
from trackdesigner.core.vehicle.params import get_vehicle
from trackdesigner.io.files import load_track

TRACKS = Path(trackdesigner.__file__).parent / "data" / "tracks"


def test_auto_yaw_holds_the_heading_for_a_slow_yawing_vehicle() -> None:
    assert resolve_yaw("auto", get_vehicle("cpc").limits.max_yaw_rate_rad_s) == "zero"
    assert resolve_yaw("auto", get_vehicle("racer").limits.max_yaw_rate_rad_s) == "forward"
    assert resolve_yaw("forward", 0.1) == "forward"
    with pytest.raises(InvalidOptionError):
        resolve_yaw("sideways", 1.0)
    spec = FlightSpec(vehicle="cpc")
    assert spec.planner_options(get_vehicle("cpc").limits).yaw == "zero"
    assert FlightSpec(auto_yaw=False).planner_options(get_vehicle("cpc").limits).yaw == "forward"


def test_sphere_waypoints_get_a_well_posed_cost() -> None:
    """Degree-5 snap with free velocities is degenerate (C2 cubic splines have zero snap); the
    planner minimises jerk there, and the path stays near the waypoints' scale."""
    track = load_track(TRACKS / "uzh_multistory_arena_penicka.json")
    planner = MinSnapPlanner(PlannerOptions(yaw="zero"))
    assert planner.for_track(track).options.minimize == 3
    res = plan_trajectory(track, PlannerOptions(yaw="zero"), TimingSpec(speed_mps=5.0),
                          repair=False)
    t = np.linspace(0.0, res.trajectory.duration_s, 4000)
    speed = np.linalg.norm(res.trajectory.evaluate(t, 1), axis=1)
    assert speed.max() < 30.0  # the degenerate solve reached 66,000 m/s
