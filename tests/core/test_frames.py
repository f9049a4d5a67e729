"""Rotation conventions and conversions (wxyz, z-y'-x'')."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from trackdesigner.core.geometry.frames import (
    euler_zyx_from_quat,
    null_space_basis,
    quat_from_euler_zyx,
    quat_from_rotmat,
    quat_normalize,
    quat_wxyz_from_xyzw,
    rotmat_from_quat,
)

angles = st.floats(-np.pi, np.pi, allow_nan=False)
quats = st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 1e-3)


@given(angles, st.floats(-1.5, 1.5), angles)
def test_euler_round_trip(yaw: float, pitch: float, roll: float) -> None:
    q = quat_from_euler_zyx(yaw, pitch, roll)
    back = quat_from_euler_zyx(*euler_zyx_from_quat(q))
    assert np.allclose(rotmat_from_quat(q), rotmat_from_quat(back), atol=1e-12)


@given(quats)
def test_rotmat_round_trip_and_orthonormal(q: list[float]) -> None:
    r = rotmat_from_quat(q)
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    back, ref = quat_from_rotmat(r), quat_normalize(q)
    assert np.allclose(back, ref, atol=1e-9) or np.allclose(back, -ref, atol=1e-9)


def test_conventions() -> None:
    # Yaw 90 deg turns body x onto world y; positive pitch tips body x down (z up).
    assert np.allclose(rotmat_from_quat(quat_from_euler_zyx(np.pi / 2, 0, 0))[:, 0], [0, 1, 0])
    assert rotmat_from_quat(quat_from_euler_zyx(0, 0.3, 0))[2, 0] < 0
    assert np.allclose(quat_wxyz_from_xyzw([0, 0, 0, 1]), [1, 0, 0, 0])


def test_gimbal_lock_round_trip_is_exact() -> None:
    q = quat_from_euler_zyx(0.4, np.pi / 2, -0.2)
    back = quat_from_euler_zyx(*euler_zyx_from_quat(q))
    assert np.allclose(rotmat_from_quat(q), rotmat_from_quat(back), atol=1e-14)


@given(st.lists(st.floats(-10, 10, allow_nan=False), min_size=3, max_size=3).filter(
    lambda v: np.linalg.norm(v) > 1e-3))
def test_null_space_basis_is_orthonormal(d: list[float]) -> None:
    n1, n2 = null_space_basis(d)
    m = np.array([np.asarray(d) / np.linalg.norm(d), n1, n2])
    assert np.allclose(m @ m.T, np.eye(3), atol=1e-12)


def test_zero_quaternion_is_refused() -> None:
    with pytest.raises(ValueError, match="zero"):
        quat_normalize([0, 0, 0, 0])
