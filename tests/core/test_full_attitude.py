"""Flying at any attitude: a vertical loop through inverted, planned for and flown by the
cpc vehicle (no tilt limit), against the same loop with a tilt cone; the limits' treatment of
"no tilt limit" in the planner's checks."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from trackdesigner.core.control.lqr import LQRController
from trackdesigner.core.control.mpc import MPCController
from trackdesigner.core.planning.feasibility import ViolationKind, check_feasibility
from trackdesigner.core.planning.minsnap import PlannerOptions
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.planning.timing import margin_limits, segment_ratios
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.sim.simulation import SimResult, Termination, simulate
from trackdesigner.core.vehicle import dynamics as dyn
from trackdesigner.core.vehicle.params import get_vehicle

from .helpers import vertical_loop_track

CPC = get_vehicle("cpc")
CPC_60 = replace(CPC, name="cpc60", max_tilt_rad=math.radians(60.0))  # the former preset
LOOP = vertical_loop_track()


@pytest.fixture(scope="module")
def loop_trajectory() -> Trajectory:
    """The loop at 8 m/s, heading fixed (cpc's yaw rate is 0.3 rad/s): thrust up to 90 % of
    the max, straight down at the top."""
    return plan_trajectory(LOOP, PlannerOptions(hover=True, yaw="zero"),
                           TimingSpec(speed_mps=8.0)).trajectory


def _tilt_deg(res: SimResult) -> np.ndarray:
    q = res.states[:, dyn.QUAT:dyn.QUAT + 4]
    return np.degrees(np.arccos(np.clip(1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1.0, 1.0)))


def test_the_loop_is_within_the_limits_only_without_a_tilt_limit(loop_trajectory) -> None:
    no_limit = check_feasibility(loop_trajectory, CPC.limits)
    assert no_limit.within_limits and not no_limit.violations_of(ViolationKind.TILT)
    assert math.degrees(no_limit.max_tilt_rad) > 179.0  # straight down at the top
    assert no_limit.ratios[ViolationKind.TILT] == 0.0
    assert 0.8 < no_limit.ratios[ViolationKind.THRUST] < 1.0
    cone = check_feasibility(loop_trajectory, CPC_60.limits)
    assert cone.violations_of(ViolationKind.TILT)
    assert cone.ratios[ViolationKind.TILT] == pytest.approx(no_limit.max_tilt_rad
                                                            / math.radians(60.0))


def test_no_tilt_limit_stays_none_in_the_planners_limits(loop_trajectory) -> None:
    m = margin_limits(CPC.limits, 0.9)
    assert m.max_tilt_rad == math.pi and not m.tilt_limited
    assert m.max_thrust_mps2 == pytest.approx(0.9 * CPC.max_thrust_mps2)
    assert margin_limits(CPC_60.limits, 0.9).max_tilt_rad == pytest.approx(math.radians(54.0))
    q = segment_ratios(loop_trajectory, CPC.limits)
    assert np.all(np.isfinite(q)) and q.max() < 1.0  # the thrust's ratio, not a tilt's
    assert segment_ratios(loop_trajectory, CPC_60.limits).max() > 1.0


@pytest.mark.parametrize("controller", [MPCController, LQRController], ids=["mpc", "lqr"])
def test_a_vertical_loop_is_flown_through_inverted(loop_trajectory, controller) -> None:
    """The default MPC (N = 10 at 20 Hz) and the LQR fly the loop through every waypoint
    (0.3 m), upside down at the top, with a small position error."""
    res = simulate(LOOP, loop_trajectory, CPC, controller(CPC))
    m = res.metrics
    assert res.termination is Termination.FINISHED and not m["crashed"]
    assert m["gates_passed"] == m["gates_total"] == len(LOOP.gates)
    tilt = _tilt_deg(res)
    assert tilt.max() > 170.0  # measured 179.9 deg (a tilt cone caps it well below 120)
    assert (tilt > 120.0).sum() > 300  # inverted for more than 0.3 s
    # measured: MPC RMSE 0.033 m, max 0.072 m; LQR 0.023 m, 0.051 m
    assert m["rmse_position_m"] < 0.1
    assert m["max_position_error_m"] < 0.2
    assert m["controller_fallbacks"] == 0


def test_a_tilt_cone_cannot_fly_the_loop(loop_trajectory) -> None:
    """The same loop with the cpc limited to 60 deg (the MPC's cone polyhedron): it misses
    the waypoints (measured: 5 of 11, position RMSE 6 m)."""
    res = simulate(LOOP, loop_trajectory, CPC_60, MPCController(CPC_60))
    m = res.metrics
    assert m["gates_passed"] < m["gates_total"]
    assert m["max_position_error_m"] > 1.0


def test_the_loop_near_full_thrust_with_the_ball_bounds_active() -> None:
    """At 8.5 m/s the bottom of the loop asks for 98 % of the max thrust, beyond the ball
    polyhedron's faces (93.4 %): the MPC's bounds are active there (OSQP solves) and it still
    flies through every waypoint (measured: 24 of 111 steps solved, RMSE 0.038 m, max
    0.083 m)."""
    traj = plan_trajectory(LOOP, PlannerOptions(hover=True, yaw="zero"),
                           TimingSpec(speed_mps=8.5)).trajectory
    mpc = MPCController(CPC)
    res = simulate(LOOP, traj, CPC, mpc)
    m = res.metrics
    assert res.termination is Termination.FINISHED
    assert m["gates_passed"] == m["gates_total"]
    assert mpc.solver_calls >= 5 and m["controller_fallbacks"] == 0
    assert _tilt_deg(res).max() > 170.0
    assert m["rmse_position_m"] < 0.1 and m["max_position_error_m"] < 0.2
