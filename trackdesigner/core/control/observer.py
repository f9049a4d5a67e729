"""A disturbance observer for the flat model: the unmodelled acceleration, estimated from the
measured state and the commands, for an offset-free MPC and LQR.

World frame z-up, SI units. Per axis the augmented model at the controller period ``dt``::

    p+ = p + dt v + dt^2/2 (m + d)
    v+ = v + dt (m + d)
    d+ = d + w          (a random walk: wind, drag the compensation misses, a mass error,
                         the inner loop's lag)

with ``m`` the net acceleration the controller meant (its command without the drag
compensation and without the estimate it subtracted) and ``p, v`` measured. The gain is the
steady-state Kalman gain of that model (``scipy.linalg.solve_discrete_are`` on the dual), the
same for the three axes. The controllers command ``m + drag - d_hat``, so that the net
acceleration ``m - d_hat + d`` is what they planned (offset-free tracking: a constant
disturbance leaves no steady error).

Tuning (:class:`ObserverConfig`): the random walk's intensity sets how fast the estimate
follows (63 % of a step in 0.2 s at 20 Hz, 0.14 s at 50 Hz, at the defaults); the
measurement noise is a few centimetres and centimetres per second, the simulator's
``--noise`` size. The estimate is clipped to ``max_accel_mps2`` so that a crash or a teleport
(the designer's reset) cannot wind it up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.types import FloatArray


@dataclass(frozen=True)
class ObserverConfig:
    """The observer's noise model (standard deviations; SI units).

    Attributes:
        disturbance_rate_std: Random-walk intensity of the disturbance, m/s^2 per sqrt(s).
        position_std_m, velocity_std_mps: Measurement noise of the flat state.
        max_accel_mps2: The estimate's bound per axis.
    """

    disturbance_rate_std: float = 1.0
    position_std_m: float = 0.02
    velocity_std_mps: float = 0.05
    max_accel_mps2: float = 15.0

    def __post_init__(self) -> None:
        for name in ("disturbance_rate_std", "position_std_m", "velocity_std_mps",
                     "max_accel_mps2"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise InvalidOptionError(f"observer {name} must be a positive number, got {v!r}")


def observer_gain(dt_s: float, config: ObserverConfig) -> FloatArray:
    """Steady-state Kalman gain L (3, 2) of the per-axis model [p, v, d] measured in (p, v):
    the update is ``s = s_pred + L (y - H s_pred)``."""
    from scipy.linalg import solve_discrete_are  # here: importing the module loads no SciPy

    A = np.array([[1.0, dt_s, 0.5 * dt_s**2], [0.0, 1.0, dt_s], [0.0, 0.0, 1.0]])
    H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    q = config.disturbance_rate_std**2 * dt_s
    Q = np.diag([1e-12, 1e-12, q])
    R = np.diag([config.position_std_m**2, config.velocity_std_mps**2])
    P = solve_discrete_are(A.T, H.T, Q, R)  # the prior covariance
    S = H @ P @ H.T + R
    L: FloatArray = P @ H.T @ np.linalg.inv(S)
    return L


@njit(cache=True, nogil=True)
def observer_update(s: FloatArray, started: np.ndarray, m: FloatArray, L: FloatArray,
                    A: FloatArray, B: FloatArray, position: FloatArray, velocity: FloatArray,
                    limit: float, d_out: FloatArray) -> None:
    """One observer step in place (compiled; the LQR's law calls it inside its own kernel):
    ``s`` (3 axes, [p, v, d]) predicted from the last net command ``m`` (3,) with the per-axis
    model ``A`` (3, 3), ``B`` (3,), corrected by the gain ``L`` (3, 2) with the measured
    ``position``, ``velocity`` (3,); the estimate (clipped to +-``limit``) into ``d_out``.
    ``started[0]`` False: the first call only takes the measurement."""
    if not started[0]:
        for ax in range(3):
            s[ax, 0], s[ax, 1], s[ax, 2] = position[ax], velocity[ax], 0.0
            d_out[ax] = 0.0
        started[0] = True
        return
    for ax in range(3):
        p = A[0, 0] * s[ax, 0] + A[0, 1] * s[ax, 1] + A[0, 2] * s[ax, 2] + B[0] * m[ax]
        v = A[1, 0] * s[ax, 0] + A[1, 1] * s[ax, 1] + A[1, 2] * s[ax, 2] + B[1] * m[ax]
        d = A[2, 0] * s[ax, 0] + A[2, 1] * s[ax, 1] + A[2, 2] * s[ax, 2] + B[2] * m[ax]
        ip, iv = position[ax] - p, velocity[ax] - v
        s[ax, 0] = p + L[0, 0] * ip + L[0, 1] * iv
        s[ax, 1] = v + L[1, 0] * ip + L[1, 1] * iv
        s[ax, 2] = min(max(d + L[2, 0] * ip + L[2, 1] * iv, -limit), limit)
        d_out[ax] = s[ax, 2]


class DisturbanceObserver:
    """The estimate of the unmodelled acceleration (3,), world frame, m/s^2.

    Call :meth:`update` once per control period with the measured flat state before
    computing the command, then :meth:`commanded` with the net acceleration the command is
    meant to give (see the module docstring). The state lives in arrays that the compiled
    LQR law updates in place (:attr:`s`, :attr:`started`, :attr:`m`).
    """

    def __init__(self, dt_s: float, config: ObserverConfig | None = None) -> None:
        self.config = config or ObserverConfig()
        self.dt_s = dt_s
        self.L = np.ascontiguousarray(observer_gain(dt_s, self.config))
        self.A = np.array([[1.0, dt_s, 0.5 * dt_s**2], [0.0, 1.0, dt_s], [0.0, 0.0, 1.0]])
        self.B = np.array([0.5 * dt_s**2, dt_s, 0.0])
        self.s = np.zeros((3, 3))
        self.started = np.zeros(1, dtype=np.bool_)
        self.m = np.zeros(3)
        self._d = np.zeros(3)

    def reset(self) -> None:
        """Forget the estimate (a new flight)."""
        self.s[:] = 0.0
        self.started[0] = False
        self.m[:] = 0.0

    @property
    def estimate_mps2(self) -> FloatArray:
        """The current disturbance estimate d_hat (3,)."""
        return self.s[:, 2].copy() if self.started[0] else np.zeros(3)

    def update(self, position_m: FloatArray, velocity_mps: FloatArray) -> FloatArray:
        """Predict from the last period's command, correct with the measured position and
        velocity (3,) each; returns d_hat (3,)."""
        observer_update(self.s, self.started, self.m, self.L, self.A, self.B,
                        np.ascontiguousarray(position_m, dtype=float),
                        np.ascontiguousarray(velocity_mps, dtype=float),
                        self.config.max_accel_mps2, self._d)
        return self._d.copy()

    def commanded(self, net_accel_mps2: FloatArray) -> None:
        """The net acceleration (3,) the controller meant over the coming period, before the
        disturbance: its command minus the drag compensation (the estimate it took off
        stays in: ``u - d_hat``)."""
        self.m[:] = net_accel_mps2
