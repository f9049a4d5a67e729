"""Feasibility checks against analytic trajectories (lines, circles, a thrust bump)."""

from __future__ import annotations

import itertools
import json
import math
import time
from math import factorial

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.planning.clearance import ClearanceConfig
from trackdesigner.core.planning.feasibility import (
    FeasibilityReport,
    ViolationKind,
    check_feasibility,
    stretch_factor_estimate,
)
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.track.model import Gate, Pole, Track
from trackdesigner.core.vehicle.params import GRAVITY_MPS2, VehicleLimits, get_vehicle

G = GRAVITY_MPS2
LOOSE = VehicleLimits(max_thrust_mps2=1e3, max_tilt_rad=math.pi / 2, max_body_rate_rad_s=1e3,
                      max_yaw_rate_rad_s=1e3, max_speed_mps=1e3)


def _limits(**kw: float) -> VehicleLimits:
    base = {"max_thrust_mps2": 1e3, "max_tilt_rad": math.pi / 2, "max_body_rate_rad_s": 1e3,
            "max_yaw_rate_rad_s": 1e3, "max_speed_mps": 1e3}
    return VehicleLimits(**(base | kw))


def _traj(durations, coefficients, yaw=None) -> Trajectory:
    durations = np.asarray(durations, dtype=float)
    gates = np.concatenate(([0.0], np.cumsum(durations)))
    return Trajectory(durations, np.asarray(coefficients, dtype=float), gates, yaw)


def _hermite(start: np.ndarray, end: np.ndarray, duration: float) -> np.ndarray:
    """Degree-7 power-basis coefficients matching derivatives 0..3 at both ends.

    start, end: shape (4, axes). Returns (axes, 8)."""
    rows = []
    for tau in (0.0, duration):
        for k in range(4):
            rows.append([factorial(j) / factorial(j - k) * tau ** (j - k) if j >= k else 0.0
                         for j in range(8)])
    return np.linalg.solve(np.array(rows), np.concatenate([start, end])).T


def _circle(radius: float, speed: float, *, turns: float = 1.0, n_seg: int = 24,
            yaw_follows: bool = False) -> Trajectory:
    """A horizontal circle at height 1 m, C^3 Hermite fit (error ~1e-9 of the radius)."""
    w = speed / radius
    total = turns * 2 * math.pi / w
    knots = np.linspace(0.0, total, n_seg + 1)

    def derivs(t: float) -> np.ndarray:
        c, s = math.cos(w * t), math.sin(w * t)
        xy = radius * np.array([[c, s], [-w * s, w * c], [-w * w * c, -w * w * s],
                                [w**3 * s, -(w**3) * c]])
        return np.column_stack([xy, [1.0, 0.0, 0.0, 0.0]])

    coef = np.stack([_hermite(derivs(a), derivs(b), b - a)
                     for a, b in itertools.pairwise(knots)])
    yaw = np.zeros((n_seg, 8))
    if yaw_follows:
        yaw[:, 0] = w * knots[:-1] + math.pi / 2
        yaw[:, 1] = w
    return _traj(np.diff(knots), coef, yaw)


def _stretched(traj: Trajectory, lam: float) -> Trajectory:
    """The same path flown lam times slower (exact uniform time scaling)."""
    scale = lam ** -np.arange(traj.degree + 1)
    return _traj(traj.durations_s * lam, traj.coefficients * scale,
                 traj.yaw_coefficients * scale)


def _line(speed: float, n_seg: int = 3, seg_s: float = 1.0) -> Trajectory:
    coef = np.zeros((n_seg, 3, 8))
    for s in range(n_seg):
        coef[s, 0, 0] = speed * seg_s * s
        coef[s, 0, 1] = speed
        coef[s, 2, 0] = 1.0
    return _traj(np.full(n_seg, seg_s), coef)


# --- straight line -----------------------------------------------------------------------
def test_line_at_constant_speed_feasible_under_limit() -> None:
    report = check_feasibility(_line(5.0), _limits(max_speed_mps=6.0))
    assert report.feasible and report.violations == ()
    assert report.max_speed_mps == pytest.approx(5.0)
    assert report.max_thrust_mps2 == pytest.approx(G)
    assert report.max_tilt_rad == pytest.approx(0.0, abs=1e-12)
    assert report.max_body_rate_rad_s == pytest.approx(0.0, abs=1e-12)
    assert stretch_factor_estimate(report) == 1.0


def test_line_too_fast_reports_one_merged_interval() -> None:
    report = check_feasibility(_line(5.0, n_seg=3), _limits(max_speed_mps=4.0))
    assert not report.feasible
    (v,) = report.violations
    assert v.kind is ViolationKind.SPEED and v.units == "m/s"
    assert (v.t_start_s, v.t_end_s) == (0.0, 3.0)
    assert v.worst_value == pytest.approx(5.0) and v.limit == 4.0
    assert report.ratios[ViolationKind.SPEED] == pytest.approx(1.25)
    assert report.max_ratio == pytest.approx(1.25)
    assert stretch_factor_estimate(report) == pytest.approx(1.25 * 1.02)
    d = v.to_dict()
    assert set(d) == {"kind", "t_start_s", "t_end_s", "segment", "worst", "limit", "units"}
    assert d["kind"] == "speed"
    json.dumps(report.to_dict())


def test_exactly_at_the_limit_is_feasible() -> None:
    assert check_feasibility(_line(5.0), _limits(max_speed_mps=5.0)).feasible


# --- circle ------------------------------------------------------------------------------
@pytest.mark.parametrize(("radius", "speed"), [(5.0, 10.0), (3.0, 4.0), (20.0, 12.0)])
def test_circle_matches_analytic_values(radius: float, speed: float) -> None:
    report = check_feasibility(_circle(radius, speed), LOOSE)
    assert report.feasible
    centripetal = speed**2 / radius
    tilt = math.atan2(centripetal, G)
    w = speed / radius
    assert report.max_speed_mps == pytest.approx(speed, rel=1e-3)
    assert report.max_thrust_mps2 == pytest.approx(math.hypot(centripetal, G), rel=1e-3)
    assert report.min_thrust_mps2 == pytest.approx(math.hypot(centripetal, G), rel=1e-3)
    assert report.max_tilt_rad == pytest.approx(tilt, rel=1e-3)
    # yaw held at 0: the whole turn rate w is perpendicular-to-z_b part w sin(tilt)
    assert report.max_body_rate_rad_s == pytest.approx(w * math.sin(tilt), rel=1e-2)
    assert report.max_yaw_rate_rad_s == pytest.approx(0.0, abs=1e-12)


def test_circle_with_yaw_following_velocity() -> None:
    radius, speed = 5.0, 10.0
    report = check_feasibility(_circle(radius, speed, yaw_follows=True), LOOSE)
    w, tilt = speed / radius, math.atan2(speed**2 / radius, G)
    assert report.max_yaw_rate_rad_s == pytest.approx(w * math.cos(tilt), rel=1e-3)
    total = math.hypot(report.max_body_rate_rad_s, report.max_yaw_rate_rad_s)
    assert total == pytest.approx(w, rel=1e-2)  # |omega| = v / R


def test_too_fast_circle_breaks_tilt_and_stretch_fixes_it() -> None:
    traj = _circle(5.0, 10.0)
    limits = _limits(max_thrust_mps2=15.0, max_tilt_rad=math.radians(45.0),
                     max_body_rate_rad_s=1.0, max_speed_mps=9.0)
    report = check_feasibility(traj, limits)
    kinds = {v.kind for v in report.violations}
    assert kinds == {ViolationKind.THRUST, ViolationKind.TILT, ViolationKind.BODY_RATE,
                     ViolationKind.SPEED}
    # analytic: tan45 = (v/lam)^2 / (R g)  ->  lam = v / sqrt(R g)
    lam_tilt = 10.0 / math.sqrt(5.0 * G)
    required = dict(report.required_stretch)
    assert required[ViolationKind.TILT] == pytest.approx(lam_tilt, rel=1e-3)
    assert required[ViolationKind.SPEED] == pytest.approx(10.0 / 9.0, rel=1e-3)
    lam_thrust = math.sqrt(20.0 / math.sqrt(15.0**2 - G**2))
    assert required[ViolationKind.THRUST] == pytest.approx(lam_thrust, rel=1e-3)
    lam = stretch_factor_estimate(report)
    assert lam == pytest.approx(lam_tilt * 1.02, rel=1e-3)
    fixed = check_feasibility(_stretched(traj, lam), limits)
    assert fixed.feasible, fixed.violations
    assert fixed.max_ratio > 0.95  # not over-stretched


@pytest.mark.parametrize("vehicle", ["racer", "crazyflie"])
def test_stretch_converges_with_drag_and_yaw(vehicle: str) -> None:
    traj = _circle(4.0, 14.0, yaw_follows=True)
    limits = get_vehicle(vehicle).limits
    report = check_feasibility(traj, limits)
    assert not report.feasible
    report = check_feasibility(_stretched(traj, stretch_factor_estimate(report)), limits)
    assert report.feasible, report.violations  # exact re-timing: one step suffices
    assert report.max_ratio > 0.95


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_body_rate_with_drag_matches_finite_differences(seed: int) -> None:
    traj = _random_traj(np.random.default_rng(seed), n_seg=1, seg_s=3.0)
    kq, kl = 0.1, 0.3
    report = check_feasibility(traj, _limits(quadratic_drag_per_m=kq, linear_drag_per_s=kl),
                               dt_s=0.001)
    t = np.linspace(0.0, traj.duration_s, 30001)
    _, v, a = traj.evaluate_up_to(t, 2)
    f = a + np.array([0.0, 0.0, G]) + (kq * np.linalg.norm(v, axis=1) + kl)[:, None] * v
    z = f / np.linalg.norm(f, axis=1)[:, None]
    # |dz_b/dt| = |omega perpendicular to z_b|; second-order at the ends too (the largest
    # rate may be at t = 0 or at the end, which the check includes)
    z_dot = np.gradient(z, t, axis=0, edge_order=2)
    assert report.max_body_rate_rad_s == pytest.approx(
        np.linalg.norm(z_dot, axis=1).max(), rel=1e-3)
    assert report.max_thrust_mps2 == pytest.approx(np.linalg.norm(f, axis=1).max(), rel=1e-6)


def test_drag_adds_to_thrust_and_tilt() -> None:
    radius, speed, k = 10.0, 8.0, 0.1
    report = check_feasibility(_circle(radius, speed), _limits(max_tilt_rad=1.5,
                                                              quadratic_drag_per_m=k))
    # drag k v^2 is tangential, centripetal v^2/R radial: both horizontal
    horizontal = math.hypot(speed**2 / radius, k * speed**2)
    assert report.max_thrust_mps2 == pytest.approx(math.hypot(horizontal, G), rel=1e-3)
    assert report.max_tilt_rad == pytest.approx(math.atan2(horizontal, G), rel=1e-3)


# --- thrust bump -------------------------------------------------------------------------
def _bump(peak: float, bump_s: float = 2.0) -> Trajectory:
    """Hover 1 s, then vertical accel a = 16 peak x^2 (1-x)^2 (x = tau / bump_s), then coast."""
    n = 8
    k = 16.0 * peak / bump_s**4
    coef = np.zeros((3, 3, n))
    coef[:, 2, 0] = 1.0
    # z = k (tau^6/30 - T tau^5/10 + T^2 tau^4/12)
    coef[1, 2, 4:7] = k * np.array([bump_s**2 / 12, -bump_s / 10, 1 / 30])
    z_end = k * bump_s**6 * (1 / 30 - 1 / 10 + 1 / 12)
    v_end = k * bump_s**5 * (1 / 5 - 1 / 2 + 1 / 3)
    coef[2, 2, :2] = [1.0 + z_end, v_end]
    return _traj([1.0, bump_s, 1.0], coef)


def test_thrust_broken_in_one_interval_reports_that_interval() -> None:
    peak, dt = 6.0, 0.001
    report = check_feasibility(_bump(peak), _limits(max_thrust_mps2=G + peak / 2), dt_s=dt)
    (v,) = report.violations
    assert v.kind is ViolationKind.THRUST and v.segment == 1 and v.units == "m/s^2"
    x_lo = (1 - math.sqrt(1 - 1 / math.sqrt(2))) / 2  # 16 x^2 (1-x)^2 = 1/2
    assert v.t_start_s == pytest.approx(1.0 + 2.0 * x_lo, abs=2 * dt)
    assert v.t_end_s == pytest.approx(1.0 + 2.0 * (1 - x_lo), abs=2 * dt)
    assert v.worst_value == pytest.approx(G + peak, rel=1e-6)
    assert report.max_tilt_rad == pytest.approx(0.0, abs=1e-12)
    assert report.max_body_rate_rad_s == pytest.approx(0.0, abs=1e-9)


def test_minimum_thrust_breach_is_reported() -> None:
    report = check_feasibility(_bump(-6.0), _limits(min_thrust_mps2=G - 3.0 - 0.5))
    (v,) = report.violations
    assert v.kind is ViolationKind.THRUST and v.limit == pytest.approx(G - 3.5)
    assert v.worst_value == pytest.approx(G - 6.0, rel=1e-4)
    assert report.ratios[ViolationKind.THRUST] > 1.0
    fixed = check_feasibility(_stretched(_bump(-6.0), stretch_factor_estimate(report)),
                              report.limits)
    assert fixed.feasible


def test_segment_end_points_are_checked_from_both_sides() -> None:
    # jerk jumps at the boundary: only the left limit at t = 1 breaks the body-rate limit
    coef = np.zeros((2, 3, 8))
    coef[0, 0, 3] = 1.0  # x = tau^3 -> jerk 6 on segment 0
    coef[0, 2, 0] = coef[1, 2, 0] = 1.0
    coef[1, 0, :3] = [1.0, 3.0, 3.0]  # continuous up to acceleration, zero jerk
    traj = _traj([1.0, 1.0], coef)
    report = check_feasibility(traj, _limits(max_body_rate_rad_s=0.1), dt_s=0.5)
    assert {v.segment for v in report.violations} == {0}


def test_speed_maximum_exact_with_coarse_sampling() -> None:
    # v = 4 tau (1 - tau) peaks at 1 m/s at tau = 0.5, between samples at dt = 0.4
    coef = np.zeros((1, 3, 8))
    coef[0, 0, 2:4] = [2.0, -4.0 / 3.0]
    report = check_feasibility(_traj([1.0], coef), LOOSE, dt_s=0.4)
    assert report.max_speed_mps == pytest.approx(1.0, rel=1e-12)


# --- agreement with Trajectory.evaluate_up_to, performance, options -----------------------
def _random_traj(rng: np.random.Generator, n_seg: int = 15, seg_s: float = 2.0) -> Trajectory:
    coef = rng.normal(size=(n_seg, 3, 8)) / np.arange(1, 9) ** 3
    return _traj(np.full(n_seg, seg_s), coef, rng.normal(size=(n_seg, 8)) / 10 ** np.arange(8))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_maxima_agree_with_trajectory_evaluation(seed: int) -> None:
    traj = _random_traj(np.random.default_rng(seed), n_seg=4)
    report = check_feasibility(traj, LOOSE, dt_s=0.01)
    t = np.linspace(0.0, traj.duration_s, 4001)
    _, v, a, j = traj.evaluate_up_to(t, 3)
    starts, ends = traj.segment_boundary_values(3)  # left limits too: segments may not join
    v, a, j = (np.concatenate([x, starts[:, k], ends[:, k]]) for k, x in ((1, v), (2, a), (3, j)))
    f = a + np.array([0.0, 0.0, G])
    c = np.linalg.norm(f, axis=1)
    z = f / c[:, None]
    rate = np.linalg.norm(j - np.sum(z * j, axis=1)[:, None] * z, axis=1) / c
    assert report.max_speed_mps >= np.linalg.norm(v, axis=1).max() - 1e-12
    assert report.max_thrust_mps2 == pytest.approx(c.max(), rel=1e-3)
    assert report.max_tilt_rad == pytest.approx(np.arccos(z[:, 2]).max(), rel=1e-3, abs=1e-9)
    assert report.max_body_rate_rad_s == pytest.approx(rate.max(), rel=1e-2)


def test_thirty_second_trajectory_checks_fast() -> None:
    traj = _random_traj(np.random.default_rng(0))
    limits = get_vehicle("racer").limits
    check_feasibility(traj, limits)
    best = math.inf
    for _ in range(10):
        start = time.perf_counter()
        report = check_feasibility(traj, limits)
        best = min(best, time.perf_counter() - start)
    assert isinstance(report, FeasibilityReport) and report.n_samples > 3000
    assert best < 0.02  # typically ~1-2 ms; generous for slow CI machines


@pytest.mark.parametrize("dt", [0.0, -0.1, float("nan"), True, 1e-9])
def test_bad_dt_refused(dt: float) -> None:
    with pytest.raises(InvalidOptionError, match="dt_s"):
        check_feasibility(_line(1.0), LOOSE, dt_s=dt)


# --- with a track: the clearance joins the report ----------------------------------------
_OLD_REPORT_KEYS = {"feasible", "violations", "max_thrust_mps2", "min_thrust_mps2",
                    "max_tilt_rad", "max_body_rate_rad_s", "max_yaw_rate_rad_s",
                    "max_speed_mps", "max_ratio", "ratios", "stretch_factor", "limits",
                    "n_samples"}


def _gate_track(z: float, *, obstacles: tuple[Pole, ...] = ()) -> Track:
    """A gate facing +x at x = 7, its centre at height ``z`` (the lines fly at z = 1)."""
    return Track("t", (Gate((7.0, 0.0, z), name="G1"),), obstacles=obstacles)


def test_without_a_track_nothing_changes() -> None:
    report = check_feasibility(_line(5.0), _limits(max_speed_mps=4.0))
    assert report.flyable is None and not report.within_limits
    assert set(report.to_dict()) == _OLD_REPORT_KEYS | {"within_limits", "flyable"}
    assert report.to_dict()["flyable"] is None


def test_a_clear_track_keeps_the_report_feasible() -> None:
    report = check_feasibility(_line(5.0), LOOSE, track=_gate_track(1.0))
    assert report.feasible and report.flyable and report.within_limits
    assert report.violations == ()


def test_a_frame_contact_makes_the_plan_infeasible_within_the_limits() -> None:
    report = check_feasibility(_line(5.0), LOOSE, track=_gate_track(1.8))  # bottom bar z 1
    assert not report.feasible and report.within_limits and report.flyable is False
    (v,) = report.violations
    assert v.kind is ViolationKind.GATE_FRAME and (v.gate, v.name) == (0, "G1")
    assert v.segment == 1 and v.units == "m"
    d = v.to_dict()
    assert {"kind", "t_start_s", "t_end_s", "segment", "worst", "limit", "units"} <= set(d)
    assert d["kind"] == "gate_frame" and d["name"] == "G1" and d["gate"] == 0
    assert d["depth_m"] == pytest.approx(0.2 + 0.025, abs=1e-5)
    assert d["description"].startswith("clips the frame of G1 by 0.22 m in segment 1")
    assert stretch_factor_estimate(report) == 1.0  # slowing down does not mend a contact
    json.dumps(report.to_dict())


def test_limits_and_clearances_are_reported_together() -> None:
    track = _gate_track(1.0, obstacles=(Pole((12.0, 0.1, 3.0), 0.05),))
    report = check_feasibility(_line(5.0), _limits(max_speed_mps=4.0), track=track,
                               clearance=ClearanceConfig(drone_radius_m=0.1, margin_m=0.02))
    kinds = [v.kind for v in report.violations]
    assert kinds == [ViolationKind.SPEED, ViolationKind.OBSTACLE]  # sorted by start time
    hit = report.violations[1]
    assert (hit.obstacle, hit.obstacle_kind) == (0, "pole")
    assert hit.limit == pytest.approx(0.12) and hit.worst_value == pytest.approx(0.05)
    assert not report.within_limits and report.flyable is False
    assert stretch_factor_estimate(report) == pytest.approx(1.25 * 1.02)
    assert report.violations[0].describe() == (
        "speed 5 m/s over the limit 4 in segment 0 (t 0.00-3.00 s)")


def test_a_clearance_config_needs_a_track() -> None:
    with pytest.raises(InvalidOptionError, match="track"):
        check_feasibility(_line(1.0), LOOSE, clearance=ClearanceConfig())
