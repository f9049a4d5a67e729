"""Yaw post-processing: psi = atan2(vy, vx) along the trajectory, as polynomials per segment.

The heading is sampled on every segment, unwrapped over the whole flight, and fitted per segment
by a polynomial of the trajectory's degree that matches psi and its rate exactly at both segment
ends (so yaw is C1 across junctions) and the samples in between in least squares.

Where the horizontal speed is below ``BLEND_SPEED_MPS`` the heading of the velocity is
ill-conditioned (its rate grows like 1/speed: a climb through a gate would ask for a spin);
there the yaw is interpolated linearly between the headings on either side, and held before the
first and after the last well-defined heading.
"""

from __future__ import annotations

from functools import cache
from typing import Literal

import numpy as np

from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.types import FloatArray

BLEND_SPEED_MPS = 0.5
SAMPLES_PER_SEGMENT = 24
# Facing the velocity turns the heading at about speed / turn radius (8 m/s round a 4 m
# radius: 2 rad/s). A vehicle whose yaw-rate limit is below this holds a fixed heading
# instead (``"auto"``): rpg_time_optimal's quadrotor (the ``cpc`` preset, 0.3 rad/s) would
# otherwise be timed by its heading, not by its thrust (laps of 300-1600 s instead of 20 s).
FORWARD_YAW_MIN_RATE_RAD_S = 1.0
YAW_POLICIES = ("auto", "forward", "zero")


def resolve_yaw(policy: str, max_yaw_rate_rad_s: float) -> Literal["forward", "zero"]:
    """The planner's yaw for ``policy``: ``"auto"`` faces the velocity (``"forward"``) unless
    the vehicle's yaw-rate limit is below ``FORWARD_YAW_MIN_RATE_RAD_S``, then ``"zero"``
    (a fixed heading); ``"forward"`` and ``"zero"`` are themselves."""
    if policy == "auto":
        return "forward" if max_yaw_rate_rad_s >= FORWARD_YAW_MIN_RATE_RAD_S else "zero"
    if policy not in ("forward", "zero"):
        raise InvalidOptionError(f"yaw must be one of {', '.join(YAW_POLICIES)}, got {policy!r}")
    return "forward" if policy == "forward" else "zero"


@cache
def _fit_operator(degree: int) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Linear map (samples psi(tau_i), psi(0), dpsi/dtau(0), psi(1), dpsi/dtau(1)) ->
    coefficients on tau in [0, 1]; also the sample times and the first and second derivative
    rows of the power basis there."""
    n = degree + 1
    tau = 0.5 - 0.5 * np.cos(np.linspace(0, np.pi, SAMPLES_PER_SEGMENT))
    V = tau[:, None] ** np.arange(n)
    C = np.zeros((4, n))
    C[0, 0] = 1.0
    C[1, 1] = 1.0
    C[2, :] = 1.0
    C[3, 1:] = np.arange(1, n)
    kkt = np.block([[2 * V.T @ V, C.T], [C, np.zeros((4, 4))]])
    rhs = np.block([[2 * V.T, np.zeros((n, 4))], [np.zeros((4, tau.size)), np.eye(4)]])
    op = np.linalg.solve(kkt, rhs)[:n]
    j = np.arange(n)
    d1 = np.where(j >= 1, j * tau[:, None] ** np.clip(j - 1, 0, None), 0.0)
    d2 = np.where(j >= 2, j * (j - 1) * tau[:, None] ** np.clip(j - 2, 0, None), 0.0)
    for a in (op, tau, d1, d2):
        a.setflags(write=False)
    return op, tau, d1, d2


def forward_yaw_coefficients(coefficients_tau: FloatArray, durations_s: FloatArray,
                             initial_yaw_rad: float | None = None) -> FloatArray:
    """Yaw polynomials facing along the horizontal velocity.

    Args:
        coefficients_tau: Position coefficients on normalised time tau = t / T per segment,
            shape (S, degree+1, 3).
        durations_s: Segment durations T, shape (S,).
        initial_yaw_rad: Heading to hold where the horizontal speed vanishes everywhere before
            (the start pose's yaw); otherwise the nearest defined heading is held.

    Returns:
        Yaw coefficients in local time (seconds), shape (S, degree+1), radians.
    """
    degree = coefficients_tau.shape[1] - 1
    op, tau, d1, d2 = _fit_operator(degree)
    T = durations_s
    vel = np.matmul(d1, coefficients_tau) / T[:, None, None]  # (S, M, 3)
    acc = np.matmul(d2, coefficients_tau) / (T * T)[:, None, None]
    vx, vy = vel[..., 0], vel[..., 1]
    sp2 = vx * vx + vy * vy
    ok = (sp2 > BLEND_SPEED_MPS**2).ravel()
    starts = np.concatenate(([0.0], np.cumsum(T)[:-1]))
    t = (starts[:, None] + tau[None, :] * T[:, None]).ravel()
    if ok.all():
        psi = np.unwrap(np.arctan2(vy, vx).ravel())
        rate = ((vx * acc[..., 1] - vy * acc[..., 0]) / sp2).ravel()
    elif not ok.any():
        psi = np.full(t.size, initial_yaw_rad or 0.0)
        rate = np.zeros(t.size)
    else:
        good = np.unwrap(np.arctan2(vy, vx).ravel()[ok])
        psi = np.interp(t, t[ok], good)
        if initial_yaw_rad is not None and not ok[0]:
            # Before the first defined heading: from the start pose's yaw (nearest turn).
            first = int(np.argmax(ok))
            y0 = good[0] + np.angle(np.exp(1j * (initial_yaw_rad - good[0])))
            psi[:first] = np.interp(t[:first], [t[0], t[first]], [y0, good[0]])
        # Slope of the interpolation (zero where the heading is held).
        t_ok = t[ok]
        j = np.clip(np.searchsorted(t_ok, t, side="right") - 1, 0, t_ok.size - 1)
        k = np.minimum(j + 1, t_ok.size - 1)
        dt = t_ok[k] - t_ok[j]
        inside = (t > t_ok[0]) & (t < t_ok[-1]) & (dt > 0)
        rate = np.where(inside, (good[k] - good[j]) / np.where(dt > 0, dt, 1.0), 0.0)
        exact = ((vx * acc[..., 1] - vy * acc[..., 0]) / np.maximum(sp2, 1e-300)).ravel()
        rate = np.where(ok, exact, rate)
    psi = psi.reshape(vx.shape)
    rate = rate.reshape(vx.shape)
    data = np.concatenate([psi, psi[:, :1], rate[:, :1] * T[:, None],
                           psi[:, -1:], rate[:, -1:] * T[:, None]], axis=1)
    coef = data @ op.T
    return coef / T[:, None] ** np.arange(degree + 1)
