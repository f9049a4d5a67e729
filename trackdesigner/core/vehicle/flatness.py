"""The flatness map (paper IV-B): desired acceleration and yaw -> collective thrust and attitude.

The paper works in NED with thrust along -z_body (eq. 15-16: ``a = u_p + g e_z``, ``u_p`` the
specific thrust). Converted to this project's z-up world and body frames (thrust along
+z_body, gravity ``-g e_z``):

* the specific thrust vector the rotors must supply is ``f = a_des + g e_z`` (m/s^2);
* eq. 22, thrust projected on the *current* body z axis and clipped: ``T = clip(f . z_b, 0,
  T_max)`` (mass-normalised, m/s^2);
* eq. 23-25, roll and pitch from the thrust direction: with ``R = Rz(psi) Ry(theta) Rx(phi)``
  and ``z' = Rz(psi)^T f / |f| = (cos(phi) sin(theta), -sin(phi), cos(phi) cos(theta))``:
  ``phi = asin(-z'_2)``, ``theta = atan2(z'_1, z'_3)``.

The functions are numba-compiled (they run inside the 1 kHz inner loop) and have plain-numpy
semantics; arrays are float64.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.vehicle.params import GRAVITY_MPS2

MIN_THRUST_DIRECTION_MPS2 = 1e-6  # below this |f| the thrust direction is undefined


@njit(cache=True, nogil=True)
def rotation_zyx(yaw: float, pitch: float, roll: float) -> FloatArray:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` (body -> world), 3x3; the arguments in the order of
    :func:`~trackdesigner.core.geometry.frames.quat_from_euler_zyx`."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    r = np.empty((3, 3))
    r[0, 0] = cy * cp
    r[0, 1] = cy * sp * sr - sy * cr
    r[0, 2] = cy * sp * cr + sy * sr
    r[1, 0] = sy * cp
    r[1, 1] = sy * sp * sr + cy * cr
    r[1, 2] = sy * sp * cr - cy * sr
    r[2, 0] = -sp
    r[2, 1] = cp * sr
    r[2, 2] = cp * cr
    return r


@njit(cache=True, nogil=True)
def desired_roll_pitch(accel_des: FloatArray, yaw: float) -> tuple[float, float]:
    """Roll and pitch (rad) that point body z along ``accel_des + g e_z`` (eq. 23-25)."""
    fx, fy, fz = accel_des[0], accel_des[1], accel_des[2] + GRAVITY_MPS2
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    if norm < MIN_THRUST_DIRECTION_MPS2:
        return 0.0, 0.0
    c, s = math.cos(yaw), math.sin(yaw)
    z1 = (c * fx + s * fy) / norm  # Rz(yaw)^T f / |f|
    z2 = (-s * fx + c * fy) / norm
    z3 = fz / norm
    roll = math.asin(min(1.0, max(-1.0, -z2)))
    pitch = math.atan2(z1, z3)
    return roll, pitch


@njit(cache=True, nogil=True)
def collective_thrust(accel_des: FloatArray, body_z: FloatArray, max_thrust_mps2: float
                      ) -> float:
    """Mass-normalised thrust (m/s^2): ``accel_des + g e_z`` projected on the current body z
    axis, clipped to [0, max_thrust_mps2] (eq. 22)."""
    t = (accel_des[0] * body_z[0] + accel_des[1] * body_z[1]
         + (accel_des[2] + GRAVITY_MPS2) * body_z[2])
    return min(max(t, 0.0), max_thrust_mps2)


@njit(cache=True, nogil=True)
def acceleration_from_attitude(thrust_mps2: float, roll: float, pitch: float, yaw: float
                               ) -> FloatArray:
    """Inverse map: the world acceleration (m/s^2) of thrust ``thrust_mps2`` along the body z
    axis of attitude (roll, pitch, yaw), with gravity."""
    r = rotation_zyx(yaw, pitch, roll)
    a = thrust_mps2 * r[:, 2].copy()
    a[2] -= GRAVITY_MPS2
    return a


def flat_to_attitude(accel_des: FloatArray, yaw: float, body_z: FloatArray,
                     max_thrust_mps2: float) -> tuple[float, float, float, float]:
    """(thrust m/s^2, roll, pitch, yaw) for a desired acceleration and yaw, given the current
    body z axis (a convenience wrapper of the compiled functions)."""
    a = np.ascontiguousarray(accel_des, dtype=float)
    roll, pitch = desired_roll_pitch(a, float(yaw))
    thrust = collective_thrust(a, np.ascontiguousarray(body_z, dtype=float), max_thrust_mps2)
    return thrust, roll, pitch, float(yaw)
