"""The paper's LQR on the flat model (paper IV-B, :mod:`flat_model`), with the reference
acceleration as feed-forward."""

from __future__ import annotations

import numpy as np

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
    drag_accel,
    drag_accel_rate,
    flat_model,
    limit_input,
    wrap_angle,
)
from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.vehicle.params import Vehicle

LQR_RATE_HZ = 50.0
"""The LQR's default control rate (the paper's), Hz."""
PAPER_Q = (20.0, 20.0, 20.0, 0.1, 0.1, 0.1, 1.0)
PAPER_R = (0.1, 0.1, 0.1, 10.0)


class LQRController:
    """The paper's LQR on the flat model, with the reference acceleration as feed-forward.

    ``u = u_ref - K (x - x_ref)``, ``u_ref = [a_ref, psi_rate_ref]``; with drag compensation the
    known drag at the reference velocity is added to the commanded acceleration. The jerk
    feed-forward is the reference jerk (plus the rate of the drag compensation).
    """

    name = "lqr"
    horizon_steps = 0  # the current reference only (no horizon)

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
        jerk = np.array(ref.jerk_mps3, dtype=float)
        if self.drag_compensation:
            u[:3] -= drag_accel(self.vehicle, ref.velocity_mps)
            jerk -= drag_accel_rate(self.vehicle, ref.velocity_mps, ref.accel_mps2)
        u = limit_input(u, self.limits)
        return ControlOutput(u[:3], float(ref.yaw_rad), float(u[3]), jerk_ff_mps3=jerk)
