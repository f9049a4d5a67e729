"""A disturbance observer for the flat model: the unmodelled acceleration, estimated from the
measured state and the commands, for an offset-free MPC and LQR.

World frame z-up, SI units. Per axis the augmented model at the controller period ``dt``::

    p+ = p + dt v + dt^2/2 (m + d)
    v+ = v + dt (m + d)
    d+ = d + w          (a random walk: wind, drag the compensation misses, a mass error,
                         the inner loop's lag)

with ``m`` the net acceleration the controller meant (its command without the drag
compensation and without the estimate it subtracted) and ``p, v`` measured. When the vehicle's
acceleration follows the command with a known lag (``lag_s`` per axis: the inner loops'
response time, :func:`~trackdesigner.core.vehicle.inner.acceleration_lag_s`), ``m`` enters
through that first-order lag, ``a' = (m - a) / tau``, integrated exactly over the period (a
fourth, unmeasured and uncorrected state ``a`` per axis): the lag is then no "disturbance" the
estimate chases and feeds back (with a lag comparable to the observer's 0.14 s it made the
LQR's steps ring). ``tau = 0`` is the model above. The gain is the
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


MODELLED_LAG_PERIODS = 1.0
"""A lag the observer predicts through only where it is longer than this many control
periods, per axis: up to a period the command's ramp over its period absorbs it (modelled,
the cpc's 0.011/0.020 s at 50 Hz raised the Split-S race line's RMSE from 0.006 to 0.055 m); a
longer one the observer must model, or it takes it for a disturbance (unmodelled, the
cf21B_500's 0.044/0.060 s crashed the lsy 2025/26 race line, the crazyflie's 0.025 s in z the
IROS 2022 one)."""


def modelled_lag_s(lag_s: tuple[float, float, float], dt_s: float
                   ) -> tuple[float, float, float]:
    """``lag_s`` (s, per world axis) where it is longer than ``MODELLED_LAG_PERIODS``
    control periods ``dt_s``, else 0."""
    x, y, z = (float(v) if v > MODELLED_LAG_PERIODS * dt_s * (1.0 + 1e-9) else 0.0
               for v in lag_s)
    return (x, y, z)


def observer_model(dt_s: float, lag_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
                   ) -> tuple[FloatArray, FloatArray]:
    """The per-axis prediction ``x+ = A[ax] x + B[ax] m`` of ``x = [p, v, d, a]`` (``a`` the
    lagged acceleration): A (3, 4, 4), B (3, 4). A first-order lag ``tau`` on ``m`` (s, per
    axis; 0: none, ``a = m``) integrated exactly over ``dt_s``."""
    A, B = np.zeros((3, 4, 4)), np.zeros((3, 4))
    for ax, tau in enumerate(lag_s):
        if not (math.isfinite(tau) and tau >= 0):
            raise InvalidOptionError(f"observer lag must be >= 0 s, got {tau!r}")
        e = math.exp(-dt_s / tau) if tau > 0 else 0.0
        g1 = tau * (1.0 - e)  # the lagged part's share of v: (a0 - m) g1
        g2 = tau * (dt_s - g1)  # and of p: (a0 - m) g2
        A[ax] = [[1.0, dt_s, 0.5 * dt_s**2, g2], [0.0, 1.0, dt_s, g1], [0.0, 0.0, 1.0, 0.0],
                 [0.0, 0.0, 0.0, e]]
        B[ax] = [0.5 * dt_s**2 - g2, dt_s - g1, 0.0, 1.0 - e]
    return A, B


@njit(cache=True, nogil=True)
def observer_update(s: FloatArray, started: np.ndarray, m: FloatArray, L: FloatArray,
                    A: FloatArray, B: FloatArray, position: FloatArray, velocity: FloatArray,
                    limit: float, d_out: FloatArray) -> None:
    """One observer step in place (compiled; the LQR's law calls it inside its own kernel):
    ``s`` (3 axes, [p, v, d, a]) predicted from the last net command ``m`` (3,) with the
    per-axis model ``A`` (3, 4, 4), ``B`` (3, 4) (:func:`observer_model`), [p, v, d] corrected
    by the gain ``L`` (3, 2) with the measured ``position``, ``velocity`` (3,); the estimate
    (clipped to +-``limit``) into ``d_out``. ``started[0]`` False: the first call only takes
    the measurement (the lagged acceleration starts at 0)."""
    if not started[0]:
        for ax in range(3):
            s[ax, 0], s[ax, 1], s[ax, 2], s[ax, 3] = position[ax], velocity[ax], 0.0, 0.0
            d_out[ax] = 0.0
        started[0] = True
        return
    pred = np.empty(4)
    for ax in range(3):
        for r in range(4):
            acc = B[ax, r] * m[ax]
            for c in range(4):
                acc += A[ax, r, c] * s[ax, c]
            pred[r] = acc
        ip, iv = position[ax] - pred[0], velocity[ax] - pred[1]
        s[ax, 0] = pred[0] + L[0, 0] * ip + L[0, 1] * iv
        s[ax, 1] = pred[1] + L[1, 0] * ip + L[1, 1] * iv
        s[ax, 2] = min(max(pred[2] + L[2, 0] * ip + L[2, 1] * iv, -limit), limit)
        s[ax, 3] = pred[3]
        d_out[ax] = s[ax, 2]


class DisturbanceObserver:
    """The estimate of the unmodelled acceleration (3,), world frame, m/s^2.

    Call :meth:`update` once per control period with the measured flat state before
    computing the command, then :meth:`commanded` with the net acceleration the command is
    meant to give (see the module docstring). The state lives in arrays that the compiled
    LQR law updates in place (:attr:`s`, :attr:`started`, :attr:`m`). ``lag_s``: the
    acceleration's first-order lag behind the command per world axis (s; module docstring).
    """

    def __init__(self, dt_s: float, config: ObserverConfig | None = None,
                 lag_s: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.config = config or ObserverConfig()
        self.dt_s = dt_s
        self.lag_s = lag_s
        """The modelled lag of the acceleration behind the command per world axis, s."""
        self.L = np.ascontiguousarray(observer_gain(dt_s, self.config))
        self.A, self.B = observer_model(dt_s, lag_s)
        self.s = np.zeros((3, 4))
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
