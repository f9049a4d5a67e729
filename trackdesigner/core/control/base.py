"""The outer controllers' interface: what they read (``Reference``, ``Horizon``), their limits
(``ControlLimits``), what they command (``ControlOutput``) and the :class:`OuterController`
protocol the simulator and the designer drive (the LQR and the MPC implement it).

Flat state ``x = [x, y, z, vx, vy, vz, psi]`` (world z-up, m, m/s, rad), input
``u = [ax, ay, az, psi_rate]`` (m/s^2, rad/s); see :mod:`flat_model`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.vehicle.dynamics import THRUST_HEADROOM_FRACTION
from trackdesigner.core.vehicle.params import GRAVITY_MPS2, Vehicle


@dataclass(frozen=True)
class Reference:
    """The trajectory's state at one time (and, for the MPC, over a horizon).

    Attributes:
        position_m, velocity_mps, accel_mps2: (3,) world frame.
        yaw_rad, yaw_rate_rad_s: heading and its rate.
        jerk_mps3: (3,) world frame, the rate of the acceleration (default zeros): the inner
            loop's body-rate feed-forward.
    """

    position_m: FloatArray
    velocity_mps: FloatArray
    accel_mps2: FloatArray
    yaw_rad: float
    yaw_rate_rad_s: float
    jerk_mps3: FloatArray = field(default_factory=lambda: np.zeros(3))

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
    """Bounds on the flat input from the vehicle: tilt of ``a + g e_z`` (rad; pi: none),
    thrust (m/s^2), yaw rate (rad/s); ``thrust_floor_mps2``: under a tilt limit, the least
    vertical specific thrust the MPC commands (m/s^2; 0: only the MPC's own minimum)."""

    max_thrust_mps2: float
    max_tilt_rad: float
    max_yaw_rate_rad_s: float
    thrust_floor_mps2: float = 0.0

    @property
    def tilt_limited(self) -> bool:
        """True if the tilt is bounded (``max_tilt_rad`` below pi); False: any attitude."""
        return self.max_tilt_rad < math.pi

    @staticmethod
    def of(vehicle: Vehicle) -> ControlLimits:
        """The vehicle's declared limits (the inner loop holds its tilt setpoint to a share
        of the tilt limit, :func:`~trackdesigner.core.vehicle.dynamics.setpoint_tilt_limit_rad`:
        given that share, the MPC held the lsy 2025/26 line's corrections to nothing and
        crashed it at gate 4). Under a tilt limit the thrust floor is the rotors' minimum
        plus ``THRUST_HEADROOM_FRACTION`` of the range, at most half g: the cf21B_500's
        IROS 2022 race line, flown with the MPC free down to 0.5 m/s^2, had its rotors on
        their floor while turning and tilted to 41.6 deg (limit 40); with the floor, 37.4."""
        floor = 0.0
        if vehicle.tilt_limited:
            lim = vehicle.limits
            floor = min(lim.min_thrust_mps2 + THRUST_HEADROOM_FRACTION * (
                lim.max_thrust_mps2 - lim.min_thrust_mps2), 0.5 * GRAVITY_MPS2)
        return ControlLimits(vehicle.max_thrust_mps2, vehicle.max_tilt_rad,
                             vehicle.max_body_rates_rad_s[2], floor)


@dataclass(frozen=True)
class ControlOutput:
    """What an outer controller commands for the next period.

    Attributes:
        accel_des_mps2: Desired world acceleration (3,) at the start of the period, handed to
            the flatness map.
        yaw_des_rad: Yaw setpoint of the attitude loop at the start of the period.
        yaw_rate_ff_rad_s: Yaw-rate feed-forward (the yaw setpoint moves on at this rate
            within the period).
        predicted: Predicted positions over the horizon (N, 3) (empty for the LQR).
        reference_horizon: Reference positions over the same horizon (N, 3).
        fallback: True if the controller had to fall back (the MPC issue counts these).
        jerk_ff_mps3: Rate of the desired acceleration (3,), world m/s^3 (default zeros):
            within the period the command moves on as ``accel_des + jerk_ff t``, and the
            attitude loop feeds forward the body rates it implies.
    """

    accel_des_mps2: FloatArray
    yaw_des_rad: float
    yaw_rate_ff_rad_s: float
    predicted: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    reference_horizon: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    fallback: bool = False
    jerk_ff_mps3: FloatArray = field(default_factory=lambda: np.zeros(3))


class OuterController(Protocol):
    """A controller on the flat model (LQR, MPC).

    Attributes:
        name: Short name (``lqr``, ``mpc``), reported in the metrics.
        dt_s: Control period, s (a multiple of the simulator's physics step).
        horizon_steps: Reference samples ahead the controller needs (0: the current only);
            with N > 0 :meth:`control` gets a :class:`Horizon` of N + 1 samples.
    """

    name: str
    dt_s: float
    horizon_steps: int

    def reset(self) -> None:
        """Forget any state from a previous flight."""
        ...

    def control(self, state: FloatArray, ref: Reference,
                horizon: Horizon | None = None) -> ControlOutput:
        """The command for the flat ``state`` (7,) tracking ``ref`` (and ``horizon``)."""
        ...
