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
    """Project a flat input onto the vehicle's limits, the yaw rate clipped. Never returns
    NaN for finite input.

    The specific thrust ``f = a + g e_z`` keeps its vertical part first (clipped to the
    thrust), so the vehicle holds altitude before it turns; its horizontal part is then
    scaled down to what is left: with a tilt limit up to 90 deg, to the tilt cone and the
    maximum thrust (``f_z >= 0``); without a tilt limit, to the ball ``|f| <= max thrust``
    (``f_z`` of either sign: downward thrust, inverted, is kept). A limit between 90 deg and
    pi: as without one, then turned toward e_z onto the cone if beyond it.
    """
    out = np.array(u, dtype=float)
    f = out[:3] + np.array([0.0, 0.0, GRAVITY_MPS2])
    tmax = limits.max_thrust_mps2
    cone = limits.max_tilt_rad <= 0.5 * np.pi
    fz = min(max(f[2], 0.0 if cone else -tmax), tmax)
    horiz = np.hypot(f[0], f[1])
    cap = np.sqrt(max(tmax**2 - fz**2, 0.0))
    if cone:
        cap = min(fz * np.tan(limits.max_tilt_rad), cap)
    scale = cap / horiz if horiz > cap else 1.0
    f = np.array([f[0] * scale, f[1] * scale, fz])
    if not cone and limits.tilt_limited:
        horiz = float(np.hypot(f[0], f[1]))
        if np.arctan2(horiz, f[2]) > limits.max_tilt_rad:
            t, norm = limits.max_tilt_rad, float(np.linalg.norm(f))
            dx, dy = (f[0] / horiz, f[1] / horiz) if horiz > 0 else (1.0, 0.0)
            f = norm * np.array([np.sin(t) * dx, np.sin(t) * dy, np.cos(t)])
    out[0:3] = f - np.array([0.0, 0.0, GRAVITY_MPS2])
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


def drag_accel_rate(vehicle: Vehicle, velocity_mps: FloatArray, accel_mps2: FloatArray
                    ) -> FloatArray:
    """The time derivative (m/s^3, world) of :func:`drag_accel` along a motion with velocity
    ``velocity_mps`` and acceleration ``accel_mps2`` (each shape (..., 3)):
    ``-(c (|v| a + (v . a / |v|) v) + k a) / m``."""
    v = np.asarray(velocity_mps, dtype=float)
    a = np.asarray(accel_mps2, dtype=float)
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    along = np.divide(np.sum(v * a, axis=-1, keepdims=True), speed,
                      out=np.zeros_like(speed), where=speed > 0)
    return -(vehicle.drag_coefficient_kg_m * (speed * a + along * v)
             + vehicle.linear_drag_coefficient_kg_s * a) / vehicle.mass_kg
