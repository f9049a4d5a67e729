"""The race line's margins (core/planning/margins.py): derived from the vehicle, planned as
penalties (gate depth, no backward pass, speed tube, headroom, jerk) and certified."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from tests.core.test_race_line import _gradient_checked
from trackdesigner.app.summary import race_summary
from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.frames import quat_from_euler_zyx
from trackdesigner.core.planning import race
from trackdesigner.core.planning.clearance import ClearanceConfig
from trackdesigner.core.planning.margins import (
    HEADROOM_FRACTION,
    LAG_UNCERTAINTY,
    TILT_CORRECTION_FRACTION,
    TILT_HEADROOM_FRACTION,
    TUBE_LAG_SCALE,
    RaceMargins,
    certify_margins,
    race_margins,
)
from trackdesigner.core.planning.minsnap import hover_point
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.track.model import Gate, Pole, StartPose, Track, with_effective_start
from trackdesigner.core.vehicle.dynamics import setpoint_tilt_limit_rad
from trackdesigner.core.vehicle.params import VehicleLimits, get_vehicle

CLEAR = ClearanceConfig(drone_radius_m=0.1)


def _gate(x: float, y: float, z: float, yaw_deg: float) -> Gate:
    return Gate((x, y, z), tuple(quat_from_euler_zyx(math.radians(yaw_deg), 0.0, 0.0)),
                0.8, 0.8)


def _hairpin() -> Track:
    """Gate 1 faces +x; gate 2 is behind it (1 m back, 1.5 m aside, facing -x): the line must
    turn back after gate 1."""
    return Track("hairpin", (_gate(3.0, 0.0, 1.2, 0.0), _gate(2.0, 1.5, 1.2, 180.0)),
                 start=StartPose((0.0, 0.0, 1.0), 0.0))


def test_the_margins_derive_from_the_vehicle_and_its_interface() -> None:
    v = get_vehicle("cf21B_500")
    lim = v.limits
    assert lim.response_lag_s == pytest.approx(v.motor_time_constant_s + 0.5 / v.command_rate_hz)
    m = race_margins(lim)
    h = HEADROOM_FRACTION * (lim.max_thrust_mps2 - lim.min_thrust_mps2)
    assert m.thrust_headroom_mps2 == pytest.approx(h)
    # jerk * (the uncompensated share of the lag) <= headroom
    assert m.max_jerk_mps3 == pytest.approx(h / (LAG_UNCERTAINTY * lim.response_lag_s))
    assert m.tube_s == pytest.approx(TUBE_LAG_SCALE * lim.response_lag_s) and m.tube0_m > 0
    # a declared tilt limit is planned to with headroom; none without a limit
    assert m.tilt_headroom_rad == pytest.approx(TILT_HEADROOM_FRACTION * lim.max_tilt_rad)
    assert race_margins(get_vehicle("racer").limits).tilt_headroom_rad == (
        0.0 if not get_vehicle("racer").tilt_limited else pytest.approx(
            TILT_HEADROOM_FRACTION * get_vehicle("racer").max_tilt_rad))
    assert m.as_record()["tilt_headroom_deg"] == pytest.approx(
        math.degrees(m.tilt_headroom_rad))
    # no declared command rate: the simulator's 50 Hz
    cf = get_vehicle("crazyflie")
    assert cf.limits.response_lag_s == pytest.approx(cf.motor_time_constant_s + 0.01)
    # given ones kept, the tube off with zeros, bad ones refused
    off = race.RaceOptions(tube0_m=0.0, tube_s=0.0, thrust_headroom_mps2=0.0).margins(lim)
    assert (off.tube0_m, off.tube_s, off.thrust_headroom_mps2) == (0.0, 0.0, 0.0)
    assert off.max_jerk_mps3 == math.inf
    with pytest.raises(InvalidOptionError, match="tube_s"):
        race.RaceOptions(tube_s=-1.0)
    with pytest.raises(InvalidOptionError, match="max_jerk"):
        RaceMargins(max_jerk_mps3=0.0)


def _objective(track: Track, lim: VehicleLimits
               ) -> tuple[race._Course, race._Objective, np.ndarray]:
    """The 3-piece race objective of ``track`` (with its hover point, the margins on) and
    its straight-line start."""
    opts = race.RaceOptions(pieces=3)
    course = race._Course(track, CLEAR, opts, hover_point(track))
    margins = opts.margins(lim, track, CLEAR)
    obj = race._Objective(course, lim, race._Geometry(track, CLEAR, margins), opts, margins)
    return course, obj, race._initial_guess(course, None, lim)


def test_the_line_keeps_the_headroom_at_both_rotor_ends_and_tilts_below_the_setpoint_bound(
        ) -> None:
    """What the race objective plans to for the cf21B_500 at the race margin (95 %): the
    least loaded rotor at least the thrust headroom above its floor (not only the 5 % of the
    range the margin leaves: at the floor the attitude loop has no torque to turn with), the
    most loaded one that far below its top, and the tilt below the inner loop's setpoint
    bound by the position loop's share, so the flight's corrections have room."""
    v = get_vehicle("cf21B_500")
    lim = v.limits
    _, obj, _ = _objective(_hairpin(), lim)
    h = obj.margins.thrust_headroom_mps2
    span = lim.max_thrust_mps2 - lim.min_thrust_mps2
    assert h > (1.0 - race.RaceOptions().limit_margin) * span  # the wider of the two here
    bottom, top = obj.consts[11], obj.consts[10]
    assert bottom == pytest.approx(lim.min_thrust_mps2 + h)
    assert top <= lim.max_thrust_mps2 - h + 1e-9
    planned_tilt = math.acos(obj.cos_tilt)
    assert planned_tilt == pytest.approx((1.0 - TILT_HEADROOM_FRACTION) * lim.max_tilt_rad)
    assert planned_tilt <= (setpoint_tilt_limit_rad(v)
                            - TILT_CORRECTION_FRACTION * lim.max_tilt_rad + 1e-9)


def test_the_margin_penalties_gradient_matches_finite_differences() -> None:
    """Gate depth, no turning back, the speed tube (bodies and ground), jerk and headroom."""
    track = with_effective_start(Track("hairpin+pole", _hairpin().gates, start=_hairpin().start,
                                       obstacles=(Pole((2.0, 0.7, 2.0), 0.05),)))
    lim = get_vehicle("crazyflie").limits
    _, obj, x = _objective(track, lim)
    x = x + 0.05 * np.random.default_rng(3).standard_normal(x.size)
    obj.w_energy, obj.mu = 1e-6, 10.0
    T, coef = obj.coefficients(x)
    assert obj._depths(T, coef, np.zeros_like(coef), np.zeros_like(T))[0] > 0  # active
    assert obj._depth_rows.shape[0] == 2
    # the no-turning-back rules active, their fade-out (a gradient in position) too
    J, gp, gv, _ = obj._directions(obj.samples(T, coef, race.PENALTY_ORDERS + 1))
    assert J > 0 and np.abs(gp).max() > 0 and np.abs(gv).max() > 0
    assert _gradient_checked(obj, x, min(x.size, 40), seed=5) >= 20


@pytest.fixture(scope="module")
def hairpin_plan() -> tuple[Track, object]:
    track = _hairpin()
    limits = get_vehicle("crazyflie").limits
    result = plan_trajectory(track, timing=TimingSpec(mode="race", pieces=2), limits=limits,
                             clearance=CLEAR)
    return with_effective_start(track), result


def test_a_gate_whose_next_gate_is_behind_it_is_passed_deep_enough(hairpin_plan) -> None:  # type: ignore[no-untyped-def]
    track, result = hairpin_plan
    line = result.race
    assert line is not None and line.certificate is not None and line.margins is not None
    cert = certify_margins(result.trajectory, track, get_vehicle("crazyflie").limits, CLEAR,
                           margins=line.margins)
    assert cert == line.certificate
    # gate 1: the line reaches frame half-depth + tube(speed) past the plane before it
    # turns back (and is that far before it on its straight approach)
    assert cert.depth_after_m[0] >= cert.required_m[0] - 1e-3, cert
    assert cert.required_m[0] >= CLEAR.frame_depth_m / 2 + line.margins.tube0_m
    assert cert.depth_before_m[1] >= cert.required_m[1] - 1e-3, cert
    assert cert.short_gates == 0
    assert cert.backward_passes == 0
    # ... and the planned limits hold as certified: the jerk bound and the thrust headroom
    m = line.margins
    lim = get_vehicle("crazyflie").limits
    assert cert.max_jerk_mps3 <= 1.05 * m.max_jerk_mps3
    assert cert.max_thrust_mps2 <= lim.max_thrust_mps2 - 0.9 * m.thrust_headroom_mps2


def test_the_certificate_counts_a_backward_pass() -> None:
    """A straight line through a gate against its axis is one backward pass; depths are
    measured from the passage."""
    from trackdesigner.core.planning.trajectory import Trajectory
    track = Track("back", (_gate(1.0, 0.0, 1.0, 180.0),), start=StartPose((0.0, 0.0, 1.0), 0.0))
    coef = np.zeros((1, 3, 8))
    coef[0, :, 0] = (0.0, 0.0, 1.0)
    coef[0, 0, 1] = 1.0  # x = t, 2 s
    traj = Trajectory(np.array([2.0]), coef, np.array([1.0]))
    cert = certify_margins(traj, track, get_vehicle("crazyflie").limits, CLEAR)
    assert cert.backward_passes == 1
    assert abs(cert.depth_after_m[0]) < 1e-2  # it turns (goes against +x) at once


def test_the_margins_are_in_the_race_record(hairpin_plan) -> None:  # type: ignore[no-untyped-def]
    _, result = hairpin_plan
    rec = race_summary(result.race, result.trajectory)["margins"]
    for key in ("thrust_headroom_mps2", "max_jerk_mps3", "tube0_m", "tube_s", "gate_depth_m",
                "min_gate_depth_m", "backward_passes", "required_gate_depth_m",
                "max_tilt_rad", "max_jerk_mps3_reached", "max_thrust_mps2_reached"):
        assert key in rec, key
    assert len(rec["gate_depth_m"]) == 2 and rec["backward_passes"] == 0
    assert rec["min_gate_depth_m"] == pytest.approx(min(rec["gate_depth_m"]))


def test_a_line_left_beyond_the_limits_is_planned_again_without_the_depth_rules(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The fallback (pipeline.DEPTH_FALLBACK_EXCESS, forced here): a second line without the
    depth rules; the one with the smaller excess is kept and its record says which."""
    from trackdesigner.core.planning import pipeline
    monkeypatch.setattr(pipeline, "DEPTH_FALLBACK_EXCESS", -np.inf)
    lines: list[race.RaceLine] = []
    real = pipeline.optimise_race_line

    def recorded(*args: Any, **kwargs: Any) -> race.RaceLine:
        line = real(*args, **kwargs)
        lines.append(line)
        return line

    monkeypatch.setattr(pipeline, "optimise_race_line", recorded)
    said: list[str] = []
    result = plan_trajectory(_hairpin(), timing=TimingSpec(mode="race", pieces=2),
                             limits=get_vehicle("crazyflie").limits, clearance=CLEAR,
                             status=said.append)
    depth_rules = [line.margins.gate_depth if line.margins else None for line in lines[:2]]
    assert depth_rules == [True, False]
    assert any("without the gate-depth rules" in m for m in said)
    first, again = lines[:2]
    kept = again if again.max_excess < first.max_excess else first
    assert result.race is not None and result.race.margins is not None
    assert result.race.margins.gate_depth is (kept is first)


def test_a_line_left_above_its_planned_tilt_is_slowed_down_to_it(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Penalty rounds that run out of iterations can leave a line above the tilt it was
    planned to (lsy summer 2025: 35 deg against 32). Forced here by flying the optimiser's
    line 15 % faster: the pipeline slows it down uniformly until its tilt is within the
    planned one (``pipeline.PLANNED_TILT_TOLERANCE_RAD``), and no further."""
    from trackdesigner.core.planning import pipeline
    from trackdesigner.core.planning.feasibility import check_feasibility
    real = pipeline.optimise_race_line
    raw: list[race.RaceLine] = []

    def hurried(*args: Any, **kwargs: Any) -> race.RaceLine:
        line = real(*args, **kwargs)
        fast = replace(line, trajectory=pipeline.time_scaled(line.trajectory, 0.85))
        raw.append(fast)
        return fast

    monkeypatch.setattr(pipeline, "optimise_race_line", hurried)
    lim = get_vehicle("crazyflie").limits
    result = plan_trajectory(_hairpin(), timing=TimingSpec(mode="race", pieces=2), limits=lim,
                             clearance=CLEAR)
    assert result.race is not None and result.race.margins is not None
    planned = result.race.margins.planned_tilt_rad(lim.max_tilt_rad, 0.95)
    assert planned == pytest.approx(0.8 * lim.max_tilt_rad)
    before = check_feasibility(raw[-1].trajectory, lim).max_tilt_rad
    after = check_feasibility(result.trajectory, lim).max_tilt_rad
    assert before > planned + pipeline.PLANNED_TILT_TOLERANCE_RAD  # the forced excess
    assert after <= planned + pipeline.PLANNED_TILT_TOLERANCE_RAD
    assert after > planned - math.radians(1.0)  # slowed to the bound, not beyond
    assert result.stretch > 1.0
    assert result.trajectory.duration_s == pytest.approx(
        raw[-1].trajectory.duration_s * result.stretch)


def test_a_start_back_through_the_opening_is_moved_around_the_frame() -> None:
    """Gate 2 straight behind gate 1: the straight-line start goes back through gate 1's
    opening (a trap for the no-backward rule: leaving the box sideways crosses the frame).
    Its free junctions go beside the frame, the start no longer passes a box backwards and
    the line planned from it passes no gate backwards."""
    track = with_effective_start(Track(
        "behind", (_gate(3.0, 0.0, 1.5, 0.0), _gate(1.5, 0.0, 1.5, 180.0)),
        start=StartPose((0.0, 0.0, 1.5), 0.0)))
    lim = get_vehicle("crazyflie").limits
    course, obj, x = _objective(track, lim)

    def backward_in_box(x: np.ndarray) -> int:
        traj = race._trajectory(obj, x)
        t = np.arange(0.0, traj.duration_s, 0.002)
        P, V = traj.evaluate_up_to(t, 1)
        n = 0
        for g, half in zip(track.gates, obj._box_half, strict=True):
            R = np.array(g.rotation)
            loc = (P - np.array(g.position)) @ R
            n += int(np.sum(np.all(np.abs(loc) <= half, axis=1) & (V @ R[:, 0] < 0)))
        return n

    assert backward_in_box(x) > 0
    moved = race._around_frames(obj, x, CLEAR)
    assert backward_in_box(moved) == 0
    g = track.gates[0]
    free = moved[course.o_free:course.o_tail].reshape(-1, 3)
    seg1 = free[2:4]  # segment 1 (gate 1 -> gate 2): beside gate 1's frame
    loc = (seg1 - np.array(g.position)) @ np.array(g.rotation)
    assert np.all(np.maximum(np.abs(loc[:, 1]) - 0.5 * g.width_m,
                             np.abs(loc[:, 2]) - 0.5 * g.height_m)
                  >= g.border_m + CLEAR.required_m)
    result = plan_trajectory(track, timing=TimingSpec(mode="race", pieces=3), limits=lim,
                             clearance=CLEAR)
    assert result.race is not None and result.race.certificate is not None
    assert result.race.certificate.backward_passes == 0
