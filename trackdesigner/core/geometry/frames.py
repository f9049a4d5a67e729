"""Rotations and every quaternion-order conversion, in one place.

Conventions: world frame z-up (x forward, y left), gravity along -z; body frame x forward,
y left, z up. Quaternions are scalar-first ``wxyz`` (viser's order) and rotate body vectors
into the world frame. Euler angles are intrinsic z-y'-x'' (yaw, pitch, roll), so
``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``; a positive pitch tips the body x-axis down.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from trackdesigner.core.geometry.types import FloatArray


def quat_normalize(q_wxyz: ArrayLike) -> FloatArray:
    """Unit quaternion (wxyz) with non-negative w; raises ValueError on a zero quaternion."""
    q = np.asarray(q_wxyz, dtype=float)
    norm = float(np.linalg.norm(q))
    if not np.isfinite(norm) or norm < 1e-12:
        raise ValueError("quaternion has zero (or non-finite) norm")
    q = q / norm
    return -q if q[0] < 0.0 else q


def quat_from_euler_zyx(yaw_rad: float, pitch_rad: float, roll_rad: float) -> FloatArray:
    """Quaternion (wxyz) of ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    cy, sy = np.cos(yaw_rad / 2), np.sin(yaw_rad / 2)
    cp, sp = np.cos(pitch_rad / 2), np.sin(pitch_rad / 2)
    cr, sr = np.cos(roll_rad / 2), np.sin(roll_rad / 2)
    q = np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )
    return quat_normalize(q)


def euler_zyx_from_quat(q_wxyz: ArrayLike) -> tuple[float, float, float]:
    """(yaw, pitch, roll) in radians of a wxyz quaternion; pitch in [-pi/2, pi/2].

    Extracted sequentially (roll, then pitch with ``atan2``, then yaw from what remains) so the
    angles rebuild the rotation to machine precision even at pitch = +-90 deg (gimbal lock),
    where ``arcsin``-based formulas lose about 1e-8.
    """
    r = rotmat_from_quat(q_wxyz)
    roll = np.arctan2(r[2, 1], r[2, 2])
    pitch = np.arctan2(-r[2, 0], np.hypot(r[2, 1], r[2, 2]))
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    rx_t = np.array([[1.0, 0.0, 0.0], [0.0, cr, sr], [0.0, -sr, cr]])
    ry_t = np.array([[cp, 0.0, -sp], [0.0, 1.0, 0.0], [sp, 0.0, cp]])
    rz = r @ rx_t @ ry_t
    return float(np.arctan2(rz[1, 0], rz[0, 0])), float(pitch), float(roll)


def rotmat_from_quat(q_wxyz: ArrayLike) -> FloatArray:
    """3x3 rotation matrix (body -> world) of a wxyz quaternion."""
    w, x, y, z = quat_normalize(q_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_rotmat(rot: ArrayLike) -> FloatArray:
    """wxyz quaternion of a 3x3 rotation matrix (Shepperd's method, numerically stable)."""
    m = np.asarray(rot, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    return quat_normalize(q)


def quat_wxyz_from_xyzw(q_xyzw: ArrayLike) -> FloatArray:
    """Reorder a scalar-last quaternion (ROS, FlightGoggles) to wxyz, normalised."""
    x, y, z, w = np.asarray(q_xyzw, dtype=float)
    return quat_normalize([w, x, y, z])


def null_space_basis(direction: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Two unit vectors orthogonal to ``direction`` and to each other (the paper's n1, n2)."""
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    n1 = np.cross(d, helper)
    n1 /= np.linalg.norm(n1)
    return n1, np.cross(d, n1)
