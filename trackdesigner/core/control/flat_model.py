"""The flat model (paper IV-B, eq. 18-21), its discretisation and the input's limits.

State ``x = [x, y, z, vx, vy, vz, psi]`` (world z-up, m, m/s, rad), input
``u = [ax, ay, az, psi_rate]`` (m/s^2, rad/s): a double integrator per axis and an integrator
for yaw. The paper's eq. 18 carries gravity as a constant input ``b g``; here ``u`` is the
total acceleration, and gravity is added back by the flatness map (``f = a + g e_z``).
Discretised exactly (zero-order hold) at the outer-loop rate.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from trackdesigner.core.control.base import ControlLimits
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.vehicle.params import GRAVITY_MPS2, Vehicle

N_STATE, N_INPUT = 7, 4


def flat_model(dt_s: float) -> tuple[FloatArray, FloatArray]:
    """Zero-order-hold discretisation (A (7, 7), B (7, 4)) of the flat model at ``dt_s``."""
    A = np.eye(N_STATE)
    A[0:3, 3:6] = dt_s * np.eye(3)
    B = np.zeros((N_STATE, N_INPUT))
    B[0:3, 0:3] = 0.5 * dt_s**2 * np.eye(3)
    B[3:6, 0:3] = dt_s * np.eye(3)
    B[6, 3] = dt_s
    return A, B


def dlqr(A: FloatArray, B: FloatArray, Q: FloatArray, R: FloatArray
         ) -> tuple[FloatArray, FloatArray]:
    """Infinite-horizon discrete LQR: gain K (u = -K x) and the Riccati solution P for the
    cost ``sum x' Q x + u' R u``."""
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, P


def wrap_angle(a: FloatArray | float) -> FloatArray | float:
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def limit_input(u: FloatArray, limits: ControlLimits) -> FloatArray:
    """Project a flat input onto the vehicle's limits: the specific thrust ``a + g e_z`` kept
    within the tilt cone and below the maximum thrust (its vertical part first, so the
    vehicle holds altitude before it turns), the yaw rate clipped. Never returns NaN."""
    out = np.array(u, dtype=float)
    f = out[:3] + np.array([0.0, 0.0, GRAVITY_MPS2])
    fz = min(max(f[2], 0.0), limits.max_thrust_mps2)
    horiz = np.hypot(f[0], f[1])
    cap = min(fz * np.tan(limits.max_tilt_rad),
              np.sqrt(max(limits.max_thrust_mps2**2 - fz**2, 0.0)))
    scale = cap / horiz if horiz > cap else 1.0
    out[0:3] = [f[0] * scale, f[1] * scale, fz - GRAVITY_MPS2]
    out[3] = np.clip(out[3], -limits.max_yaw_rate_rad_s, limits.max_yaw_rate_rad_s)
    return out


def drag_accel(vehicle: Vehicle, velocity_mps: FloatArray) -> FloatArray:
    """The drag acceleration (m/s^2, world) the vehicle model predicts at ``velocity_mps``
    (shape (..., 3)) in still air; a controller compensates by subtracting it from its
    commanded acceleration."""
    v = np.asarray(velocity_mps, dtype=float)
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    return -(vehicle.drag_coefficient_kg_m * speed * v
             + vehicle.linear_drag_coefficient_kg_s * v) / vehicle.mass_kg
