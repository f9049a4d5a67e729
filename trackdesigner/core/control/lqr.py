"""The flat model (paper IV-B, eq. 18-21) and the LQR on it.

State ``x = [x, y, z, vx, vy, vz, psi]`` (world z-up, m, m/s, rad), input
``u = [ax, ay, az, psi_rate]`` (m/s^2, rad/s): a double integrator per axis and an integrator
for yaw. The paper's eq. 18 carries gravity as a constant input ``b g``; here ``u`` is the
total acceleration, and gravity is added back by the flatness map (``f = a + g e_z``).
Discretised exactly (zero-order hold) at the outer-loop rate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.frames import FloatArray
from trackdesigner.core.vehicle.params import GRAVITY_MPS2, Vehicle

N_STATE, N_INPUT = 7, 4
LQR_RATE_HZ = 50.0
"""The LQR's default control rate (the paper's), Hz."""
PAPER_Q = (20.0, 20.0, 20.0, 0.1, 0.1, 0.1, 1.0)
PAPER_R = (0.1, 0.1, 0.1, 10.0)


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


@dataclass(frozen=True)
class Reference:
    """The trajectory's state at one time (and, for the MPC, over a horizon).

    Attributes:
        position_m, velocity_mps, accel_mps2: (3,) world frame.
        yaw_rad, yaw_rate_rad_s: heading and its rate.
    """

    position_m: FloatArray
    velocity_mps: FloatArray
    accel_mps2: FloatArray
    yaw_rad: float
    yaw_rate_rad_s: float

    @property
    def state(self) -> FloatArray:
        """The flat state (7,)."""
        return np.concatenate([self.position_m, self.velocity_mps, [self.yaw_rad]])


@dataclass(frozen=True)
class Horizon:
    """The reference over a prediction horizon, sampled at the controller's period.

    Attributes:
        states: Flat reference states at t_k, t_k+1, ..., t_k+N, shape (N+1, 7).
        inputs: Reference inputs [a (3), psi_rate] at the same times, shape (N+1, 4).
    """

    states: FloatArray
    inputs: FloatArray


@dataclass(frozen=True)
class ControlLimits:
    """Bounds on the flat input from the vehicle: tilt of ``a + g e_z``, thrust, yaw rate."""

    max_thrust_mps2: float
    max_tilt_rad: float
    max_yaw_rate_rad_s: float

    @staticmethod
    def of(vehicle: Vehicle) -> ControlLimits:
        return ControlLimits(vehicle.max_thrust_mps2, vehicle.max_tilt_rad,
                             vehicle.max_body_rates_rad_s[2])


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


@dataclass(frozen=True)
class ControlOutput:
    """What an outer controller commands for the next period.

    Attributes:
        accel_des_mps2: Desired world acceleration (3,), handed to the flatness map.
        yaw_des_rad: Yaw setpoint of the attitude loop.
        yaw_rate_ff_rad_s: Yaw-rate feed-forward.
        predicted: Predicted positions over the horizon (N, 3) (empty for the LQR).
        reference_horizon: Reference positions over the same horizon (N, 3).
        fallback: True if the controller had to fall back (the MPC issue counts these).
    """

    accel_des_mps2: FloatArray
    yaw_des_rad: float
    yaw_rate_ff_rad_s: float
    predicted: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    reference_horizon: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    fallback: bool = False


class LQRController:
    """The paper's LQR on the flat model, with the reference acceleration as feed-forward.

    ``u = u_ref - K (x - x_ref)``, ``u_ref = [a_ref, psi_rate_ref]``; with drag compensation the
    known drag at the reference velocity is added to the commanded acceleration.
    """

    name = "lqr"
    horizon_steps = 0

    def __init__(self, vehicle: Vehicle, rate_hz: float = LQR_RATE_HZ, *,
                 Q: tuple[float, ...] = PAPER_Q, R: tuple[float, ...] = PAPER_R,
                 drag_compensation: bool = True) -> None:
        if not (np.isfinite(rate_hz) and 1.0 <= rate_hz <= 1000.0):
            raise InvalidOptionError(f"controller rate must be 1-1000 Hz, got {rate_hz}")
        if len(Q) != N_STATE or len(R) != N_INPUT or min(R) <= 0 or min(Q) < 0:
            raise InvalidOptionError("LQR weights: Q needs 7 values >= 0 and R 4 values > 0")
        self.vehicle = vehicle
        self.dt_s = 1.0 / rate_hz
        self.A, self.B = flat_model(self.dt_s)
        self.K, self.P = dlqr(self.A, self.B, np.diag(Q), np.diag(R))
        self.limits = ControlLimits.of(vehicle)
        self.drag_compensation = drag_compensation

    def reset(self) -> None:
        """No internal state."""

    def control(self, state: FloatArray, ref: Reference, horizon: Horizon | None = None
                ) -> ControlOutput:
        """Command for the flat ``state`` (7,) tracking ``ref`` (the horizon is unused)."""
        err = state - ref.state
        err[6] = wrap_angle(err[6])
        u = np.concatenate([ref.accel_mps2, [ref.yaw_rate_rad_s]]) - self.K @ err
        if self.drag_compensation:
            u[:3] -= drag_accel(self.vehicle, ref.velocity_mps)
        u = limit_input(u, self.limits)
        return ControlOutput(u[:3], float(ref.yaw_rad), float(u[3]))
