"""The pipeline: timing choices, feasibility stretching, yaw."""

from __future__ import annotations

import numpy as np
import pytest

from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.planning.minsnap import PlannerOptions
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.planning.trajectory import arc_length_m
from trackdesigner.core.vehicle.params import get_vehicle
from trackdesigner.io.builtin import default_track

from .helpers import curve_track


def test_target_mean_speed_is_met_with_optimised_timing() -> None:
    track = default_track()
    res = plan_trajectory(track, timing=TimingSpec(speed_mps=9.0, optimize=True))
    mean = arc_length_m(res.trajectory) / res.trajectory.duration_s
    assert mean == pytest.approx(9.0, rel=2e-3)
    assert res.timing is not None and res.timing.converged


def test_feasible_stretches_until_the_limits_hold() -> None:
    track = default_track()
    limits = get_vehicle("racer").limits
    fast = plan_trajectory(track, timing=TimingSpec(speed_mps=14.0), limits=limits)
    assert fast.feasibility is not None and not fast.feasibility.feasible
    fixed = plan_trajectory(track, timing=TimingSpec(speed_mps=14.0), limits=limits,
                            make_feasible=True)
    assert fixed.feasibility is not None and fixed.feasibility.feasible
    assert fixed.stretch > 1.0
    assert fixed.trajectory.duration_s == pytest.approx(fast.trajectory.duration_s
                                                        * fixed.stretch)
    # Not stretched far beyond what is needed.
    assert fixed.feasibility.max_ratio > 0.9


def test_forward_yaw_faces_the_velocity_and_is_c1() -> None:
    track = curve_track(8, radius=15.0, start=True)
    res = plan_trajectory(track, PlannerOptions(yaw="forward"))
    traj = res.trajectory
    # From rest the yaw blends from the start pose's heading to the direction of motion over
    # the first segment; from the first gate on it faces the velocity.
    assert traj.yaw(0.0)[0] == pytest.approx(track.start.yaw_rad, abs=1e-9)
    t = np.linspace(traj.segment_start_times_s[1], traj.duration_s, 400)
    v = traj.evaluate(t, 1)
    psi, _ = traj.yaw(t)
    err = np.angle(np.exp(1j * (psi - np.arctan2(v[:, 1], v[:, 0]))))
    assert np.abs(err).max() < 0.02
    starts = traj.segment_start_times_s[1:]
    for dt in (0.0,):
        left = traj.yaw(starts - 1e-9 + dt)
        right = traj.yaw(starts + 1e-9 + dt)
        assert np.allclose(left[0], right[0], atol=1e-6)
        assert np.allclose(left[1], right[1], atol=1e-4)


def test_zero_yaw_is_zero() -> None:
    res = plan_trajectory(curve_track(5), PlannerOptions(yaw="zero"))
    psi, rate = res.trajectory.yaw(np.linspace(0, res.trajectory.duration_s, 50))
    assert np.all(psi == 0) and np.all(rate == 0)


def test_vertical_climb_does_not_spin_the_yaw() -> None:
    """Through a gate facing up the horizontal velocity vanishes: yaw is interpolated."""
    from trackdesigner.core.geometry.frames import quat_from_euler_zyx
    from trackdesigner.core.track.model import Gate, StartPose, Track

    up = tuple(quat_from_euler_zyx(0.0, -np.pi / 2, 0.0))  # local x along world +z
    track = Track("climb", (Gate((5.0, 0.0, 3.0), up), Gate((10.0, 0.0, 3.0))),
                  start=StartPose((0.0, 0.0, 1.0), 0.0))
    res = plan_trajectory(track, timing=TimingSpec(speed_mps=3.0))
    _, rate = res.trajectory.yaw(np.linspace(0, res.trajectory.duration_s, 2000))
    assert np.all(np.isfinite(rate))
    assert np.abs(rate).max() < 20.0


def test_options_must_match_a_given_planner() -> None:
    from trackdesigner.core.planning.minsnap import MinSnapPlanner

    with pytest.raises(InvalidOptionError):
        plan_trajectory(curve_track(4), PlannerOptions(degree=7),
                        planner=MinSnapPlanner(PlannerOptions()))
    with pytest.raises(InvalidOptionError):
        plan_trajectory(curve_track(4), make_feasible=True)
    with pytest.raises(InvalidOptionError):
        TimingSpec(alpha=1.0)
