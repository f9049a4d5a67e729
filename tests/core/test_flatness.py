"""The flatness map inverts: acceleration -> attitude and thrust -> acceleration."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from trackdesigner.core.geometry.frames import quat_from_euler_zyx, rotmat_from_quat
from trackdesigner.core.vehicle.flatness import (
    acceleration_from_attitude,
    collective_thrust,
    desired_roll_pitch,
    flat_to_attitude,
    rotation_zyx,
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
