"""The flatness map inverts: acceleration -> attitude and thrust -> acceleration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from trackdesigner.core.geometry.frames import (
    euler_zyx_from_quat,
    quat_from_euler_zyx,
    rotmat_from_quat,
)
from trackdesigner.core.vehicle.flatness import (
    HEADING_FADE,
    acceleration_from_attitude,
    body_rate_feedforward,
    collective_thrust,
    desired_attitude,
    desired_roll_pitch,
    flat_to_attitude,
    heading_target,
    heading_weight,
    limit_tilt_into,
    rotation_zyx,
    tilt_attitude,
)
from trackdesigner.core.vehicle.params import GRAVITY_MPS2

accel = st.floats(-30.0, 30.0, allow_nan=False)


@given(accel, accel, st.floats(-9.0, 30.0), st.floats(-np.pi, np.pi))
def test_round_trip(ax: float, ay: float, az: float, yaw: float) -> None:
    a = np.array([ax, ay, az])
    roll, pitch = desired_roll_pitch(a, yaw)
    body_z = rotation_zyx(yaw, pitch, roll)[:, 2].copy()
    thrust = collective_thrust(a, body_z, 1e3)
    assert thrust == pytest.approx(np.linalg.norm(a + np.array([0, 0, GRAVITY_MPS2])), rel=1e-9)
    assert np.allclose(acceleration_from_attitude(thrust, roll, pitch, yaw), a, atol=1e-9)


def test_rotation_matches_frames_convention() -> None:
    r, p, y = 0.3, -0.4, 2.0
    assert np.allclose(rotation_zyx(y, p, r), rotmat_from_quat(quat_from_euler_zyx(y, p, r)))


def test_hover_and_forward_acceleration() -> None:
    thrust, roll, pitch, _ = flat_to_attitude([0, 0, 0], 0.0, [0, 0, 1], 40.0)
    assert thrust == pytest.approx(GRAVITY_MPS2) and roll == 0 and pitch == 0
    # Accelerating along +x with yaw 0 pitches the nose down (positive pitch, z-up frame).
    _, roll, pitch, _ = flat_to_attitude([GRAVITY_MPS2, 0, 0], 0.0, [0, 0, 1], 40.0)
    assert pitch == pytest.approx(np.pi / 4) and abs(roll) < 1e-12
    # Along +y with yaw 0: roll negative (right-hand rotation about x tips z towards -y).
    _, roll, _, _ = flat_to_attitude([0, GRAVITY_MPS2, 0], 0.0, [0, 0, 1], 40.0)
    assert roll == pytest.approx(-np.pi / 4)


def test_thrust_is_projected_on_the_current_axis_and_clipped() -> None:
    a = np.array([0.0, 0.0, 0.0])
    tilted = rotation_zyx(0.0, 0.0, 0.5)[:, 2].copy()
    assert collective_thrust(a, tilted, 40.0) == pytest.approx(GRAVITY_MPS2 * np.cos(0.5))
    assert collective_thrust(np.array([0.0, 0.0, -20.0]), np.array([0.0, 0.0, 1.0]), 40.0) == 0.0
    assert collective_thrust(np.array([0.0, 0.0, 100.0]), np.array([0.0, 0.0, 1.0]), 40.0) == 40.0


# --- the full attitude (any tilt, inverted included) ------------------------------------------
LIPSCHITZ = 1.0 + np.pi / np.arcsin(HEADING_FADE)  # tilt, plus the half-turn over the fade band


def _sweep(plane_azimuth: float, yaw: float, step_deg: float, magnitude: float = 15.0
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The thrust direction swept once round a vertical great circle (upright -> horizontal
    -> straight down -> horizontal -> upright) in the plane at ``plane_azimuth``; the
    reference attitude follows the thrust without turning (tilt only), as a vehicle that yaws
    slowly would. Returns the sweep angles (K,), specific thrusts (K, 3), desired attitudes
    (K, 4)."""
    th = np.radians(np.arange(0.0, 360.0 + step_deg / 2, step_deg))
    f = magnitude * np.stack([np.sin(th) * np.cos(plane_azimuth),
                              np.sin(th) * np.sin(plane_azimuth), np.cos(th)], axis=1)
    base = quat_from_euler_zyx(yaw, 0.0, 0.0)
    out = np.empty((th.size, 4))
    for k in range(th.size):
        a = f[k] - np.array([0.0, 0.0, GRAVITY_MPS2])
        base = tilt_attitude(a, base)
        out[k] = desired_attitude(a, yaw, base)
    return th, f, out


@pytest.mark.parametrize(("plane_deg", "yaw_deg"), [(0.0, 0.0), (90.0, 0.0), (5.0, 0.0),
                                                    (45.0, 20.0), (200.0, 20.0), (-60.0, 150.0)])
def test_attitude_is_continuous_through_horizontal_and_inverted(plane_deg: float,
                                                                yaw_deg: float) -> None:
    """Body z follows f exactly; neighbouring attitudes stay close (the same bound per degree
    of sweep at 0.5 and 0.1 degree steps: continuous, not merely small steps) and on the same
    side of the double cover (no sign flip for the error law to take the long way round)."""
    yaw = np.radians(yaw_deg)
    for step in (0.5, 0.1):
        th, f, q = _sweep(np.radians(plane_deg), yaw, step)
        z = np.array([rotmat_from_quat(qk)[:, 2] for qk in q])
        np.testing.assert_allclose(z, f / np.linalg.norm(f, axis=1, keepdims=True), atol=1e-9)
        dots = np.sum(q[1:] * q[:-1], axis=1)
        assert dots.min() > 0.99
        angle = 2.0 * np.arccos(np.clip(dots, -1.0, 1.0))
        assert angle.max() <= 1.02 * LIPSCHITZ * np.radians(step)  # measured <= 12.61 step
    # the heading is the ZYX yaw upright, inverted (nose along the heading) and back upright
    half = th.size // 2
    assert np.degrees(th[half]) == pytest.approx(180.0)
    for k in (0, half, th.size - 1):
        assert math.remainder(euler_zyx_from_quat(q[k])[0] - yaw, math.tau) == pytest.approx(
            0.0, abs=1e-6)


def test_rolling_over_needs_no_heading_rotation() -> None:
    """Thrust swept in the plane across the heading (a roll to inverted and on round): the
    nose stays on the heading throughout: every step is the tilt step, nothing more."""
    th, _, q = _sweep(np.radians(120.0), np.radians(30.0), 1.0)
    angle = 2.0 * np.arccos(np.clip(np.sum(q[1:] * q[:-1], axis=1), -1.0, 1.0))
    np.testing.assert_allclose(angle, np.radians(1.0), atol=1e-9)
    x = np.array([rotmat_from_quat(qk)[:, 0] for qk in q])
    np.testing.assert_allclose(x, np.tile([np.cos(np.radians(30.0)),
                                           np.sin(np.radians(30.0)), 0.0], (th.size, 1)),
                               atol=1e-9)


def test_heading_fades_where_the_thrust_passes_the_heading() -> None:
    """Thrust along the heading direction x_C: the heading is undefined there, no turn about z
    (the tilt only); near it the turn toward the heading target is scaled down linearly, so
    it never jumps."""
    yaw = 0.4
    base = quat_from_euler_zyx(yaw + 1.0, 0.0, 0.0)  # the nose 1 rad off the heading
    turns = []
    for tilt in (0.0, 1e-4, 0.05, 0.1, 0.2, 0.4):  # the thrust axis above x_C by ``tilt``
        z = np.array([np.cos(yaw) * np.cos(tilt), np.sin(yaw) * np.cos(tilt), np.sin(tilt)])
        a = 20.0 * z - np.array([0.0, 0.0, GRAVITY_MPS2])
        tilted = tilt_attitude(a, base)
        q = desired_attitude(a, yaw, tilted)
        r1, r = rotmat_from_quat(tilted), rotmat_from_quat(q)
        np.testing.assert_allclose(r[:, 2], z, atol=1e-12)  # the heading turn keeps body z
        v = heading_target(z, yaw)
        weight = heading_weight(z, yaw)
        assert weight == pytest.approx(min(1.0, np.linalg.norm(v) / HEADING_FADE))
        delta = math.atan2(float(np.cross(r1[:, 0], v) @ z), float(r1[:, 0] @ v))
        turn = math.atan2(float(np.cross(r1[:, 0], r[:, 0]) @ z), float(r1[:, 0] @ r[:, 0]))
        assert turn == pytest.approx(weight * delta, abs=1e-9)
        turns.append(turn)
    assert abs(turns[0]) < 1e-12 and abs(turns[1]) < 1e-3  # continuous at the singular axis
    assert abs(turns[-1]) > 0.5
    # the heading target is the nose of ZYX yaw psi upright and inverted, unit there
    for zc in (1.0, -1.0):
        v = heading_target(np.array([0.0, 0.0, zc]), yaw)
        np.testing.assert_allclose(v, [np.cos(yaw), np.sin(yaw), 0.0], atol=1e-12)


def test_euler_map_jumps_where_the_full_attitude_does_not() -> None:
    """The paper's Euler map (eq. 23-25) flips its roll/pitch as the thrust rolls past 90 deg;
    the quaternion map moves one step."""
    before = np.array([0.0, -np.sin(np.radians(89.5)), np.cos(np.radians(89.5))]) * 12.0
    after = np.array([0.0, -np.sin(np.radians(90.5)), np.cos(np.radians(90.5))]) * 12.0
    g = np.array([0.0, 0.0, GRAVITY_MPS2])
    euler = [quat_from_euler_zyx(0.0, *desired_roll_pitch(f - g, 0.0)[::-1]) for f in (before,
                                                                                       after)]
    assert 2.0 * np.arccos(min(1.0, abs(float(euler[0] @ euler[1])))) > np.radians(170.0)
    q0 = desired_attitude(before - g, 0.0, quat_from_euler_zyx(0.0, 0.0, np.radians(89.5)))
    q1 = desired_attitude(after - g, 0.0, q0)
    assert 2.0 * np.arccos(min(1.0, float(q0 @ q1))) == pytest.approx(np.radians(1.0),
                                                                       abs=1e-9)


def test_body_rate_feedforward_is_the_thrust_direction_rate() -> None:
    """f turning at 3 rad/s in a vertical plane (through inverted): the feed-forward is the
    rate of its direction, in the body frame; the yaw rate adds psi_rate z_z about z."""
    omega, mag = 3.0, 14.0
    for t in np.linspace(0.0, 2.0, 9):
        th = omega * t
        f = mag * np.array([np.sin(th), 0.0, np.cos(th)])
        fdot = mag * omega * np.array([np.cos(th), 0.0, -np.sin(th)])
        a = f - np.array([0.0, 0.0, GRAVITY_MPS2])
        q = quat_from_euler_zyx(0.0, 0.0, 0.0)
        q = tilt_attitude(a, q) if np.cos(th) > -0.99 else quat_from_euler_zyx(np.pi, 0.0, np.pi)
        rate = body_rate_feedforward(q, a, fdot, np.pi / 2, 0.0)  # a heading across the plane
        world = rotmat_from_quat(q) @ rate
        np.testing.assert_allclose(world, [0.0, omega, 0.0], atol=1e-9)
    level = quat_from_euler_zyx(0.3, 0.0, 0.0)
    np.testing.assert_allclose(body_rate_feedforward(level, np.zeros(3), np.zeros(3), 0.3, 0.7),
                               [0.0, 0.0, 0.7], atol=1e-12)
    inverted = quat_from_euler_zyx(0.3, 0.0, np.pi)  # thrust down: world yaw is -body z
    a_inv = np.array([0.0, 0.0, -2.0 * GRAVITY_MPS2])
    np.testing.assert_allclose(body_rate_feedforward(inverted, a_inv, np.zeros(3), 0.3, 0.7),
                               [0.0, 0.0, -0.7], atol=1e-12)


def test_collective_thrust_clips_to_the_minimum() -> None:
    a = np.zeros(3)
    down = np.array([0.0, 0.0, -1.0])  # body z pointing down: projection negative
    assert collective_thrust(a, down, 40.0) == 0.0
    assert collective_thrust(a, down, 40.0, 2.0) == 2.0
    assert collective_thrust(np.array([0.0, 0.0, -30.0]), down, 40.0, 2.0) == pytest.approx(
        30.0 - GRAVITY_MPS2)


def _limited(accel: np.ndarray, jerk: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray,
                                                                          bool]:
    a, j = np.array(accel, dtype=float), np.empty(3)
    bounded = limit_tilt_into(a, np.asarray(jerk, dtype=float), limit, np.array([0.0, 0.0, 1.0]),
                              j)
    return a, j, bounded


def _tilt(accel: np.ndarray) -> float:
    f = accel + np.array([0.0, 0.0, GRAVITY_MPS2])
    return math.atan2(math.hypot(f[0], f[1]), f[2])


@pytest.mark.parametrize("accel", [(30.0, -10.0, 2.0), (5.0, 0.0, -9.0), (3.0, 4.0, -30.0),
                                   (0.0, 0.0, -20.0)])
@pytest.mark.parametrize("limit_deg", [40.0, 45.0, 90.0, 135.0])
def test_limit_tilt_bounds_the_thrust_direction_vertical_first(accel: tuple[float, ...],
                                                              limit_deg: float) -> None:
    limit = math.radians(limit_deg)
    a0 = np.array(accel)
    jerk = np.array([3.0, -2.0, 1.5])
    a, j, bounded = _limited(a0, jerk, limit)
    assert bounded == (_tilt(a0) > limit)
    if not bounded:
        np.testing.assert_array_equal(a, a0)
        np.testing.assert_array_equal(j, jerk)
        return
    assert _tilt(a) == pytest.approx(limit, abs=1e-9)
    f0, f = a0[2] + GRAVITY_MPS2, a[2] + GRAVITY_MPS2
    if f0 > 0.0 and limit_deg < 90.0:  # the vertical component kept, the horizontal scaled
        assert f == pytest.approx(f0, rel=1e-12)
        assert a[0] * a0[1] - a[1] * a0[0] == pytest.approx(0.0, abs=1e-9)
        assert a[:2] @ a0[:2] > 0.0
    # the bounded command's rate is the derivative of the bound along the jerk
    h = 1e-6
    plus, _, _ = _limited(a0 + h * jerk, jerk, limit)
    minus, _, _ = _limited(a0 - h * jerk, jerk, limit)
    if np.linalg.norm(a0[:2]) > 0.0:
        np.testing.assert_allclose(j, (plus - minus) / (2 * h), atol=1e-5)


def test_limit_tilt_without_a_limit_changes_nothing() -> None:
    a0, jerk = np.array([0.0, 30.0, -40.0]), np.array([1.0, 2.0, 3.0])  # upside down
    a, j, bounded = _limited(a0, jerk, math.pi)
    assert not bounded
    np.testing.assert_array_equal(a, a0)
    np.testing.assert_array_equal(j, jerk)
