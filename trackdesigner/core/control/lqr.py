"""The paper's LQR on the flat model (paper IV-B, :mod:`flat_model`), with the reference
acceleration as feed-forward."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from trackdesigner.core.control.base import (
    ControlLimits,
    ControlOutput,
    Horizon,
    Reference,
)
from trackdesigner.core.control.flat_model import (
    N_INPUT,
    N_STATE,
    dlqr,
    flat_model,
)
from trackdesigner.core.control.observer import (
    DisturbanceObserver,
    ObserverConfig,
    modelled_lag_s,
    observer_update,
)
from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.vehicle.inner import acceleration_lag_s
from trackdesigner.core.vehicle.params import GRAVITY_MPS2, Vehicle

LQR_RATE_HZ = 50.0
"""The LQR's default control rate (the paper's), Hz."""
PAPER_Q = (20.0, 20.0, 20.0, 0.1, 0.1, 0.1, 1.0)
PAPER_R = (0.1, 0.1, 0.1, 10.0)


class LQRController:
    """The paper's LQR on the flat model, with the reference acceleration as feed-forward.

    ``u = u_ref - K (x - x_ref)``, ``u_ref = [a_ref, psi_rate_ref]``; with drag compensation the
    known drag at the reference velocity is added to the commanded acceleration, and with the
    disturbance observer (:mod:`observer`, on by default; it models the vehicle's
    acceleration lag, :func:`~trackdesigner.core.vehicle.inner.acceleration_lag_s`) its
    estimate of the unmodelled acceleration is taken off. The jerk feed-forward is the
    reference jerk (plus the rate of the drag compensation).
    """

    name = "lqr"
    horizon_steps = 0  # the current reference only (no horizon)

    def __init__(self, vehicle: Vehicle, rate_hz: float = LQR_RATE_HZ, *,
                 Q: tuple[float, ...] = PAPER_Q, R: tuple[float, ...] = PAPER_R,
                 drag_compensation: bool = True, disturbance_observer: bool = True,
                 observer: ObserverConfig | None = None) -> None:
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
        self.observer = (DisturbanceObserver(
            self.dt_s, observer, modelled_lag_s(acceleration_lag_s(vehicle), self.dt_s))
            if disturbance_observer else None)
        self.K = np.ascontiguousarray(self.K)
        self._lim = np.array([self.limits.max_thrust_mps2, self.limits.max_tilt_rad,
                              self.limits.max_yaw_rate_rad_s])
        self._drag = np.array([1.0 if drag_compensation else 0.0,
                               vehicle.drag_coefficient_kg_m / vehicle.mass_kg,
                               vehicle.linear_drag_coefficient_kg_s / vehicle.mass_kg])
        self._out = np.zeros(7)
        self._dummy_s, self._dummy_m = np.zeros((3, 4)), np.zeros(3)
        self._dummy_flag = np.zeros(1, dtype=np.bool_)
        self._dummy_L = np.zeros((3, 2))
        self._dummy_A, self._dummy_B = np.zeros((3, 4, 4)), np.zeros((3, 4))

    def reset(self) -> None:
        """Forget the disturbance estimate."""
        if self.observer is not None:
            self.observer.reset()

    def control(self, state: FloatArray, ref: Reference, horizon: Horizon | None = None
                ) -> ControlOutput:
        """Command for the flat ``state`` (7,) tracking ``ref`` (the horizon is unused)."""
        out = self.command(state, ref.position_m, ref.velocity_mps, ref.accel_mps2,
                           ref.yaw_rad, ref.yaw_rate_rad_s, ref.jerk_mps3)
        return ControlOutput(out[:3].copy(), float(ref.yaw_rad), float(out[3]),
                             jerk_ff_mps3=out[4:7].copy())

    def command(self, state: FloatArray, p: FloatArray, v: FloatArray, a: FloatArray,
                yaw: float, yaw_rate: float, jerk: FloatArray) -> FloatArray:
        """The compiled law on plain arrays: [accel (3), yaw rate, jerk (3)] (7,), in a
        buffer reused by the next call (the simulator's fast path)."""
        ob = self.observer
        if ob is None:
            lqr_law(state, p, v, a, yaw, yaw_rate, jerk, self.K, self._lim, self._drag,
                     False, self._dummy_s, self._dummy_flag, self._dummy_m, self._dummy_L,
                     self._dummy_A, self._dummy_B, 0.0, self._out)
        else:
            lqr_law(state, p, v, a, yaw, yaw_rate, jerk, self.K, self._lim, self._drag,
                     True, ob.s, ob.started, ob.m, ob.L, ob.A, ob.B, ob.config.max_accel_mps2,
                     self._out)
        return self._out


@njit(cache=True, nogil=True)
def _limit_input_into(u: FloatArray, tmax: float, max_tilt: float, ymax: float) -> None:
    """:func:`~.flat_model.limit_input` in place on ``u`` (4,) (compiled, the same rule)."""
    fx, fy, fz0 = u[0], u[1], u[2] + GRAVITY_MPS2
    cone = max_tilt <= 0.5 * math.pi
    fz = min(max(fz0, 0.0 if cone else -tmax), tmax)
    horiz = math.hypot(fx, fy)
    cap = math.sqrt(max(tmax * tmax - fz * fz, 0.0))
    if cone:
        cap = min(fz * math.tan(max_tilt), cap)
    scale = cap / horiz if horiz > cap else 1.0
    fx, fy = fx * scale, fy * scale
    if not cone and max_tilt < math.pi:
        horiz = math.hypot(fx, fy)
        if math.atan2(horiz, fz) > max_tilt:
            norm = math.sqrt(fx * fx + fy * fy + fz * fz)
            dx, dy = (fx / horiz, fy / horiz) if horiz > 0 else (1.0, 0.0)
            fx, fy, fz = (norm * math.sin(max_tilt) * dx, norm * math.sin(max_tilt) * dy,
                          norm * math.cos(max_tilt))
    u[0], u[1], u[2] = fx, fy, fz - GRAVITY_MPS2
    u[3] = min(max(u[3], -ymax), ymax)


@njit(cache=True, nogil=True)
def lqr_law(state: FloatArray, p: FloatArray, v: FloatArray, a: FloatArray, yaw: float,
             yaw_rate: float, jerk: FloatArray, K: FloatArray, lim: FloatArray,
             drag: FloatArray, observe: bool, s: FloatArray, started: np.ndarray,
             m: FloatArray, L: FloatArray, A: FloatArray, B: FloatArray, obs_limit: float,
             out: FloatArray) -> None:
    """The LQR's command (see :class:`LQRController`) into ``out`` (7,): the input
    [a (3), psi_rate] after the limits, then the jerk feed-forward (3). ``lim``: max thrust,
    max tilt, max yaw rate; ``drag``: on (0/1), quadratic and linear drag over mass."""
    err = np.empty(7)
    for i in range(3):
        err[i] = state[i] - p[i]
        err[3 + i] = state[3 + i] - v[i]
    err[6] = (state[6] - yaw + math.pi) % (2.0 * math.pi) - math.pi
    u = np.empty(4)
    for r in range(4):
        acc = 0.0
        for c in range(7):
            acc += K[r, c] * err[c]
        u[r] = (a[r] if r < 3 else yaw_rate) - acc
    comp = np.zeros(3)
    for i in range(3):
        out[4 + i] = jerk[i]
    if drag[0] > 0.5:
        speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        along = (v[0] * a[0] + v[1] * a[1] + v[2] * a[2]) / speed if speed > 0 else 0.0
        for i in range(3):
            comp[i] = drag[1] * speed * v[i] + drag[2] * v[i]
            out[4 + i] += drag[1] * (speed * a[i] + along * v[i]) + drag[2] * a[i]
    if observe:
        d = np.empty(3)
        observer_update(s, started, m, L, A, B, state[0:3].copy(), state[3:6].copy(),
                        obs_limit, d)
        for i in range(3):
            u[i] -= d[i]
    for i in range(3):
        u[i] += comp[i]
    _limit_input_into(u, lim[0], lim[1], lim[2])
    if observe:
        for i in range(3):
            m[i] = u[i] - comp[i]
    for i in range(4):
        out[i] = u[i]
