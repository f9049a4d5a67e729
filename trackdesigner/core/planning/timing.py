"""Segment durations: constant speed (the paper's linear-velocity assumption) and optimised.

The optimised timing minimises ``J(T) + alpha * sum(T)`` (paper eq. 13) over log-durations by
Newton's method with the exact gradient and Hessian of the optimal cost (see
:func:`planner.duration_derivatives`), eigenvalues taken in absolute value so every step is a
descent step, and a backtracking line search. It converges in a handful of iterations on every
track tried, where the paper's attempt "was slow and often did not converge".

Knobs a user understands: with no bound active the optimal cost is homogeneous,
``J(c T) = c^(1-2r) J(T)``, so the optimal *distribution* of time does not depend on alpha, and
alpha only sets the total. A target lap time (or a target mean speed) is therefore met by
re-scaling alpha, ``alpha' = alpha (sum T / lap)^(2r)``, and a Newton polish.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.linalg.lapack

from trackdesigner.core.errors import InvalidOptionError, PlanningError
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.planning.feasibility import (
    check_feasibility,
)
from trackdesigner.core.planning.layout import fix_in_band
from trackdesigner.core.planning.minsnap import (
    MAX_DURATION_S,
    MIN_DURATION_S,
    MinSnapPlanner,
    Solution,
    check_durations,
    knot_positions,
    planned_course,
    segment_count,
)
from trackdesigner.core.planning.trajectory import Trajectory, falling_factorials
from trackdesigner.core.track.checks import gate_label
from trackdesigner.core.track.model import Track
from trackdesigner.core.vehicle.params import GRAVITY_MPS2, VehicleLimits

MIN_SEPARATION_M = 1e-3


def duration_derivatives(planner: MinSnapPlanner, track: Track, sol: Solution
                         ) -> tuple[FloatArray, FloatArray]:
    """Gradient (S,) and Hessian (S, S) of the optimal cost with respect to the durations.

    The constraints do not depend on the durations in the Hermite form, so by the envelope
    theorem the gradient is the partial derivative at the optimal end derivatives. The Hessian
    adds the response of the optimum: ``diag(J_TT) - G^T (2 P_ff)^-1 G`` with
    ``G = d(grad_z J)/dT`` over the free variables (active bounds held fixed).
    """
    course = planned_course(track, sol.trajectory.n_segments, planner.options.hover)
    lay, sys_ = planner.layout(course), sol.system
    assert sys_ is not None
    T, h = sys_.T, sol.hermite
    W1h = np.matmul(planner.segment_weights(T, 1), h)
    grad = np.sum(h * W1h, axis=(1, 2))
    j_tt = np.sum(h * np.matmul(planner.segment_weights(T, 2), h), axis=(1, 2))
    g_local = 2.0 * np.matmul(np.swapaxes(sys_.M, -1, -2), W1h[..., None])[..., 0]  # (S, nh, 3)
    G = np.zeros((lay.nv, lay.S))
    seg = np.broadcast_to(np.arange(lay.S)[:, None, None], lay.var_index.shape)
    ok = lay.var_index >= 0
    G[lay.var_index[ok], seg[ok]] = g_local[ok]
    ab = sys_.ab
    if sol.active_bounds.size:
        fixed = np.zeros(lay.nv, dtype=bool)
        fixed[sol.active_bounds] = True
        ab = fix_in_band(lay, ab, fixed)
        G[fixed] = 0.0
    c, info = scipy.linalg.lapack.dpbtrf(ab, lower=0)
    if info != 0:
        raise PlanningError("the cost matrix is not positive definite")
    X, info = scipy.linalg.lapack.dpbtrs(c, G, lower=0)
    hess = np.diag(j_tt) - 0.5 * (G.T @ X)
    return grad, 0.5 * (hess + hess.T)


def segment_lengths(track: Track, hover: bool = False) -> FloatArray:
    """Straight-line length of every segment, shape (S,), metres (with ``hover``, the last is
    the braking segment's to :func:`~.minsnap.hover_point`); refuses coincident points."""
    pts = knot_positions(track, hover)
    d = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    close = np.flatnonzero(d < MIN_SEPARATION_M)
    if close.size:
        i = int(close[0])
        off = int(track.start is not None)
        passages = track.passages
        what = (f"passages {i - off + 1} and {i - off + 2}, "
                + " and ".join(gate_label(track, passages[p % len(passages)])
                               for p in (i - off, i - off + 1)) + "," if i >= off
                else f"the start and the first gate, {gate_label(track, passages[0])},")
        if hover and i == d.size - 1:
            what = "the last gate and the hover after it (an arena wall?)"
        raise PlanningError(f"{what} coincide (closer than {MIN_SEPARATION_M} m); "
                            "consecutive points of the course must be apart")
    return d


def constant_speed_durations(track: Track, speed_mps: float, hover: bool = False
                             ) -> FloatArray:
    """Durations at ``speed_mps`` along the straight lines (the paper's assumption); the first
    segment from a start at rest takes twice as long (the mean speed of a uniform
    acceleration from rest to ``speed_mps``), and so does, with ``hover``, the last: the
    braking to the hover (a uniform deceleration, ``2 d_end / speed``)."""
    if not (np.isfinite(speed_mps) and speed_mps > 0):
        raise InvalidOptionError(f"speed must be positive and finite, got {speed_mps}")
    with np.errstate(over="ignore"):  # a tiny speed gives inf, refused just below
        T = segment_lengths(track, hover) / speed_mps
    if track.start is not None:
        T[0] *= 2.0
    if hover:
        T[-1] *= 2.0
    check_durations(T, T.size)
    return T


@dataclass(frozen=True)
class TimingResult:
    """Outcome of the duration optimisation.

    Attributes:
        durations_s: Optimal durations, shape (S,).
        alpha: The time weight finally used (cost units per second).
        iterations: Newton iterations over all stages.
        converged: Whether the stopping test was met (else ``reason`` says why not).
        reason: Why it stopped.
        cost: Snap (or jerk...) cost of the final solution.
        lap_time_s: Sum of the durations.
    """

    durations_s: FloatArray
    alpha: float
    iterations: int
    converged: bool
    reason: str
    cost: float
    lap_time_s: float


def _objective(sol: Solution, T: FloatArray, alpha: float | None, r2m1: int) -> float:
    """``J + alpha sum T``, or with ``alpha=None`` the scale-free ``log J + (2r-1) log sum T``
    whose minimisers are the optimal distributions of time (any total)."""
    if alpha is None:
        return float(np.log(max(sol.cost, 1e-300)) + r2m1 * np.log(T.sum()))
    return sol.cost + alpha * float(T.sum())


def _newton(planner: MinSnapPlanner, track: Track, T0: FloatArray, alpha: float | None, *,
            rel_tol: float, max_iter: int, speed_bounds: bool = True
            ) -> tuple[FloatArray, Solution, int, bool, str]:
    """Minimise :func:`_objective` over log-durations within the duration limits.

    A trial point whose QP fails counts as a rejected step (the line search halves it)."""
    lo_s, hi = np.log(MIN_DURATION_S), np.log(MAX_DURATION_S)
    r2m1 = 2 * planner.options.minimize - 1
    theta = np.clip(np.log(T0), lo_s, hi)

    def evaluate(th: FloatArray) -> tuple[Solution, float]:
        sol = planner.solve(track, np.exp(th), yaw=False, speed_bounds=speed_bounds)
        return sol, _objective(sol, np.exp(th), alpha, r2m1)

    sol, f = evaluate(theta)
    cost0 = sol.cost
    for it in range(1, max_iter + 1):
        T = np.exp(theta)
        if alpha is None and not sol.cost > 1e-12 * max(cost0, 1e-300):
            return T, sol, it, True, "the cost vanishes: every distribution of time is optimal"
        grad_T, hess_T = duration_derivatives(planner, track, sol)
        if alpha is None:  # derivatives of log J + (2r-1) log sum T
            J, tot = sol.cost, T.sum()
            g_rel = grad_T / J
            hess_T = hess_T / J - np.outer(g_rel, g_rel) - r2m1 / tot**2
            grad_T = g_rel + r2m1 / tot
        else:
            grad_T = grad_T + alpha
        g = T * grad_T
        H = T[:, None] * hess_T * T[None, :] + np.diag(g)
        free = ~(((theta <= lo_s) & (g > 0)) | ((theta >= hi) & (g < 0)))
        if not free.any():
            return T, sol, it, True, "every duration is at its limit"
        if not np.all(np.isfinite(H)):
            raise PlanningError("time optimisation: non-finite derivatives (degenerate track?)")
        step = np.zeros_like(theta)
        w, V = np.linalg.eigh(H[np.ix_(free, free)])
        scale_free = alpha is None
        w = np.maximum(np.abs(w), 1e-8 * max(np.abs(w).max(), 1e-300))
        step[free] = -V @ ((V.T @ g[free]) / w)
        if scale_free:  # the objective is flat along a common scaling: do not move there
            step -= step.mean()
        big = np.abs(step).max()
        if big > 2.0:
            step *= 2.0 / big  # at most a factor e^2 per iteration
        slope = float(g @ step)
        t = 1.0
        while True:
            trial = np.clip(theta + t * step, lo_s, hi)
            try:
                sol_t, f_t = evaluate(trial)
            except PlanningError:
                if t < 1e-6:
                    raise
                t *= 0.5
                continue
            if f_t <= f + 1e-4 * t * slope or t < 1e-6:
                break
            t *= 0.5
        moved = float(np.abs(trial - theta).max())
        theta, sol, f_prev, f = trial, sol_t, f, f_t
        if moved < rel_tol:
            return np.exp(theta), sol, it, True, f"durations changed by < {rel_tol:g} relative"
        if t < 1e-6 and f >= f_prev:
            return np.exp(theta), sol, it, False, "line search failed to decrease the objective"
    return np.exp(theta), sol, max_iter, False, f"no convergence in {max_iter} iterations"


def optimize_durations(planner: MinSnapPlanner, track: Track, *, alpha: float | None = None,
                       lap_time_s: float | None = None, initial_s: FloatArray | None = None,
                       rel_tol: float = 1e-4, max_iter: int = 50) -> TimingResult:
    """Durations minimising ``cost + alpha * total time``; give ``alpha`` or ``lap_time_s``.

    With ``lap_time_s`` the total is held at that value and the distribution is optimal.
    ``initial_s`` (default: constant speed) only seeds the iteration. Stage 1 finds the optimal
    distribution (scale-free objective); stage 2 sets the total (exactly by homogeneity) and,
    if a bound breaks homogeneity (a minimum gate speed, a duration limit), polishes with the
    alpha objective, re-scaling alpha until the lap time is met.
    """
    if (alpha is None) == (lap_time_s is None):
        raise InvalidOptionError("give exactly one of alpha and lap_time_s")
    if alpha is not None and not (np.isfinite(alpha) and alpha > 0):
        raise InvalidOptionError(f"alpha must be positive and finite, got {alpha}")
    if lap_time_s is not None and not (np.isfinite(lap_time_s) and lap_time_s > 0):
        raise InvalidOptionError(f"lap time must be positive and finite, got {lap_time_s}")
    r2 = 2 * planner.options.minimize
    hover = planner.options.hover
    n_seg = segment_count(track, hover)
    if lap_time_s is not None and not (n_seg * MIN_DURATION_S <= lap_time_s
                                       <= n_seg * MAX_DURATION_S):
        raise InvalidOptionError(
            f"lap time {lap_time_s:g} s is outside what {n_seg} segments of "
            f"{MIN_DURATION_S}-{MAX_DURATION_S} s can take")
    if initial_s is None and planner.options.within_opening:
        # Seed with the exact-centre optimum: its QPs are direct solves, not OSQP's.
        centre = MinSnapPlanner(replace(planner.options, within_opening=False))
        initial_s = optimize_durations(centre, track, alpha=alpha, lap_time_s=lap_time_s,
                                       rel_tol=rel_tol, max_iter=max_iter).durations_s
    T = (constant_speed_durations(track, 1.0, hover) if initial_s is None
         else np.array(initial_s, float))
    if lap_time_s is not None:
        T = T * (lap_time_s / T.sum())
    # The bounds only bind far from the optimum, where they would make every trial point an
    # inequality-constrained QP: find the distribution without them; stage 2 re-imposes them.
    T, sol, total_iter, ok, reason = _newton(planner, track, T, None, rel_tol=rel_tol,
                                             max_iter=max_iter, speed_bounds=False)
    # Total time: by homogeneity the alpha-optimal scale is ((2r-1) J / (alpha sum T))^(1/2r).
    if lap_time_s is None:
        if not sol.cost > 1e-12:  # a straight course: no snap (or jerk...) at any timing
            raise InvalidOptionError(
                "this course is a straight line: it costs nothing at any speed, so a time "
                "weight (alpha) makes it infinitely fast; give a lap time or a speed instead")
        with np.errstate(over="ignore", divide="ignore"):
            T = T * ((r2 - 1) * sol.cost / (alpha * T.sum())) ** (1.0 / r2)
    else:
        T = T * (lap_time_s / T.sum())
    T = np.clip(T, MIN_DURATION_S, MAX_DURATION_S)
    sol = planner.solve(track, T, yaw=False)
    a = alpha if alpha is not None else (r2 - 1) * sol.cost / T.sum()
    homogeneous = sol.active_bounds.size == 0 and np.all(
        (T > MIN_DURATION_S) & (T < MAX_DURATION_S))
    if ok and not homogeneous:
        for _ in range(10):
            T, sol, iters, ok, reason = _newton(planner, track, T, a, rel_tol=rel_tol,
                                                max_iter=max_iter)
            total_iter += iters
            if lap_time_s is None or not ok:
                break
            ratio = T.sum() / lap_time_s
            if abs(ratio - 1.0) < rel_tol:
                break
            a *= ratio**r2
            T = T / ratio
        if lap_time_s is not None:
            T = np.clip(T * (lap_time_s / T.sum()), MIN_DURATION_S, MAX_DURATION_S)
            sol = planner.solve(track, T, yaw=False)
    check_durations(T, T.size)
    if not np.all(np.isfinite(T)):
        raise PlanningError("time optimisation produced non-finite durations")
    return TimingResult(T, float(a), total_iter, ok, reason, sol.cost, float(T.sum()))


# --- within the vehicle's limits ------------------------------------------------------------

Status = Callable[[str], object]
"""``status(message)``: what a planning step is doing now (a round of the within-limits
timing, a probe of the constant speed, a repair round), called at every round so that a
caller can show progress; core never prints it."""

DEFAULT_LIMIT_MARGIN = 0.9
SEGMENT_SAMPLES = 24  # per segment, ends included, for the per-segment ratios
LIMITS_MAX_ITER = 40
SHRINK_TOLERANCE = 0.03  # a segment within 3 % of a limit is not shrunk further
CONSTANT_SPEED_REL_TOL = 0.005
MAX_CONSTANT_SPEED_MPS = 100.0  # the bisection's upper end when the vehicle's is higher
LIMITS_TARGET = 0.995  # the loop aims each segment just inside the margin
STALL_TOLERANCE = 0.002
STALL_ROUNDS = 4


def margin_limits(limits: VehicleLimits, margin: float) -> VehicleLimits:
    """``limits`` with every maximum (thrust, tilt, rates, speed) times ``margin`` in (0, 1];
    the minimum thrust is raised to ``min / margin`` and the drag is kept. No tilt limit
    (``max_tilt_rad`` = pi) stays none."""
    if isinstance(margin, bool) or not (isinstance(margin, int | float) and math.isfinite(margin)
                                        and 0.0 < margin <= 1.0):
        raise InvalidOptionError(f"limit_margin must be in (0, 1], got {margin!r}")
    thrust = limits.max_thrust_mps2 * margin
    if not thrust > GRAVITY_MPS2:
        raise InvalidOptionError(
            f"limit_margin {margin:g}: {margin:g} x the max thrust "
            f"{limits.max_thrust_mps2:.3g} m/s^2 does not exceed g; the vehicle could not hover "
            "within the margin (use a larger limit_margin)")
    tilt = limits.max_tilt_rad * margin if limits.tilt_limited else limits.max_tilt_rad
    return replace(limits, max_thrust_mps2=thrust, max_tilt_rad=tilt,
                      max_body_rate_rad_s=limits.max_body_rate_rad_s * margin,
                      max_yaw_rate_rad_s=limits.max_yaw_rate_rad_s * margin,
                      max_speed_mps=limits.max_speed_mps * margin,
                      min_thrust_mps2=min(limits.min_thrust_mps2 / margin, 0.5 * GRAVITY_MPS2)
                      if limits.min_thrust_mps2 > 0 else 0.0)


def segment_ratios(traj: Trajectory, limits: VehicleLimits,
                   samples: int = SEGMENT_SAMPLES) -> FloatArray:
    """Per segment, the factor ``q`` by which it is too fast for ``limits`` (> 1: too fast,
    < 1: slack), shape (S,), from ``samples`` points per segment.

    Each quantity is turned into a time-scale ratio by the power law it follows when a segment
    is slowed down: the thrust beyond gravity and the tangent of the tilt scale with 1/T^2
    (square root), the body rates about as 1/T^1.5-1/T^2 (taken as 1/T^2, square root), the yaw
    rate and the speed with 1/T. The flat map is as :mod:`~.feasibility`'s, drag included.
    """
    n = traj.degree + 1
    u = np.linspace(0.0, 1.0, samples)
    tau = traj.durations_s[:, None] * u[None, :]  # (S, K)
    powers = tau[..., None] ** np.arange(n)  # (S, K, n)
    c = traj.coefficients  # (S, 3, n)

    def deriv(k: int) -> FloatArray:
        ff = falling_factorials(n - 1, k)[k:]
        return np.einsum("sai,ski->ska", c[..., k:] * ff, powers[..., : n - k])

    vel, acc, jerk = deriv(1), deriv(2), deriv(3) if n > 3 else np.zeros_like(c[:, None, :, 0])
    speed = np.sqrt(np.einsum("ska,ska->sk", vel, vel))
    kq, kl = limits.quadratic_drag_per_m, limits.linear_drag_per_s
    f = acc + kl * vel
    fdot = jerk + kl * acc
    if kq > 0:
        along = np.divide(np.einsum("ska,ska->sk", vel, acc), speed,
                          out=np.zeros_like(speed), where=speed > 0)
        f = f + kq * speed[..., None] * vel
        fdot = fdot + kq * (speed[..., None] * acc + along[..., None] * vel)
    f[..., 2] += GRAVITY_MPS2
    thrust = np.sqrt(np.einsum("ska,ska->sk", f, f))
    safe = np.maximum(thrust, 1e-9)
    g = GRAVITY_MPS2
    q = np.sqrt(np.maximum(thrust - g, 0.0) / (limits.max_thrust_mps2 - g))
    if limits.min_thrust_mps2 > 0:
        q = np.maximum(q, np.sqrt(np.maximum(g - thrust, 0.0) / (g - limits.min_thrust_mps2)))
    q = np.maximum(q, _tilt_ratio(f, limits.max_tilt_rad))
    ft = np.einsum("ska,ska->sk", f, fdot) / (safe * safe)
    perp = fdot - ft[..., None] * f
    rate = np.sqrt(np.einsum("ska,ska->sk", perp, perp)) / safe
    q = np.maximum(q, np.sqrt(rate / limits.max_body_rate_rad_s))
    if n > 1 and np.any(traj.yaw_coefficients):
        yc = traj.yaw_coefficients[:, 1:] * np.arange(1, n)  # (S, n-1)
        psi_rate = np.einsum("si,ski->sk", yc, powers[..., : n - 1])
        yaw_rate = np.abs(psi_rate * f[..., 2] / safe)
        q = np.maximum(q, yaw_rate / limits.max_yaw_rate_rad_s)
    q = np.maximum(q, speed / limits.max_speed_mps)
    out: FloatArray = q.max(axis=1)
    if traj.pieces is not None:  # per segment: the worst of its pieces
        out = np.maximum.reduceat(out, np.concatenate(([0], np.cumsum(traj.pieces)[:-1])))
    return out


@dataclass(frozen=True)
class ConstantSpeedResult:
    """The fastest constant speed (the paper's timing) within some limits, by bisection.

    Attributes:
        speed_mps: The fastest feasible constant speed found (to ``rel_tol``).
        durations_s: Its durations, shape (S,).
        feasible: Whether ``speed_mps`` passed :func:`~.feasibility.check_feasibility` (False:
            even ``min_speed_mps`` broke a limit; then ``speed_mps`` is that speed).
        probes: Plans solved.
    """

    speed_mps: float
    durations_s: FloatArray
    feasible: bool
    probes: int


def fastest_constant_speed(planner: MinSnapPlanner, track: Track, limits: VehicleLimits, *,
                           rel_tol: float = CONSTANT_SPEED_REL_TOL,
                           min_speed_mps: float = 0.05, status: Status | None = None
                           ) -> ConstantSpeedResult:
    """The fastest constant speed whose plan meets ``limits``, by bisection on the speed.

    The bisection runs on the quick per-segment check (:func:`segment_ratios`), bracketed
    from the vehicle's top speed; its answer is then confirmed by
    :func:`~.feasibility.check_feasibility` (the dense check), slowing down by ``rel_tol``
    steps until that passes too. At a constant speed the plans at two speeds are time-scalings
    of each other (exactly while no gate-speed bound is active), so the ratio at one speed
    predicts the next probe closely. ``status`` is told each probe.
    """
    probes = 0
    hover = planner.options.hover

    def ratio(v: float) -> tuple[float, Solution]:
        nonlocal probes
        probes += 1
        if status is not None:
            status(f"fastest constant speed: probe {probes}, {v:.3g} m/s")
        sol = planner.solve(track, constant_speed_durations(track, v, hover))
        return float(segment_ratios(sol.trajectory, limits).max()), sol

    hi = min(limits.max_speed_mps, MAX_CONSTANT_SPEED_MPS)
    q, _ = ratio(hi)
    lo = hi
    while q > 1.0:  # walk down by the predicted factor until a probe is within the limits
        hi = lo
        if lo <= min_speed_mps:
            break
        lo = max(lo / min(max(q, 1.0 + rel_tol) * 1.01, 10.0), min_speed_mps)
        q, _ = ratio(lo)
    while hi / lo > 1.0 + rel_tol:
        mid = math.sqrt(lo * hi)
        if ratio(mid)[0] <= 1.0:
            lo = mid
        else:
            hi = mid
    for _ in range(50):  # the dense check has the last word
        probes += 1
        if status is not None:
            status(f"fastest constant speed: dense check {probes}, {lo:.3g} m/s")
        sol = planner.solve(track, constant_speed_durations(track, lo, hover))
        if check_feasibility(sol.trajectory, limits).feasible:
            return ConstantSpeedResult(lo, constant_speed_durations(track, lo, hover), True, probes)
        if lo <= min_speed_mps:
            break
        lo = max(lo / (1.0 + 2 * rel_tol), min_speed_mps)
    return ConstantSpeedResult(lo, constant_speed_durations(track, lo, hover), False, probes)


def _tilt_ratio(f: FloatArray, max_tilt_rad: float) -> FloatArray:
    """Per sample of the specific thrust ``f`` (..., 3), the tilt's time-scale ratio: below a
    90 deg limit ``sqrt(tan(tilt) / tan(max))`` (tan(tilt) scales with 1/T^2); up to pi the
    angle itself, ``sqrt(tilt / max)``; zero (no constraint) without a tilt limit."""
    if max_tilt_rad >= math.pi:
        return np.zeros(f.shape[:-1])
    horiz = np.hypot(f[..., 0], f[..., 1])
    if max_tilt_rad >= 0.5 * math.pi:
        ratio: FloatArray = np.sqrt(np.arctan2(horiz, f[..., 2]) / max_tilt_rad)
        return ratio
    tan_tilt = np.where(f[..., 2] > 1e-9, horiz / np.maximum(f[..., 2], 1e-9), 1e3)
    out: FloatArray = np.sqrt(tan_tilt / math.tan(max_tilt_rad))
    return out


@dataclass(frozen=True)
class LimitsTimingResult:
    """Outcome of :func:`within_limits_durations`.

    Attributes:
        durations_s: The durations, shape (S,).
        margin: The fraction of the vehicle's limits planned to.
        iterations: Rounds of the per-segment loop (plan, check, re-time).
        converged: True when the plan meets the margin and no segment can shrink by more than
            ``SHRINK_TOLERANCE`` without it or a neighbour breaking it; False: the iteration
            cap was reached (the fastest feasible iterate is kept).
        reason: Why it stopped, and whether the constant-speed timing was chosen.
        lap_time_s: Sum of the durations.
        constant_speed_mps: The fastest feasible constant speed (the fallback).
        constant_lap_time_s: Its lap time.
        used_constant_speed: True when the constant speed was at least as fast and is returned.
        feasible: Whether the returned durations passed the dense check within the margin.
    """

    durations_s: FloatArray
    margin: float
    iterations: int
    converged: bool
    reason: str
    lap_time_s: float
    constant_speed_mps: float
    constant_lap_time_s: float
    used_constant_speed: bool
    feasible: bool

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-friendly values (no durations)."""
        return {"margin": self.margin, "iterations": self.iterations,
                "converged": self.converged, "reason": self.reason,
                "lap_time_s": self.lap_time_s, "constant_speed_mps": self.constant_speed_mps,
                "constant_lap_time_s": self.constant_lap_time_s,
                "used_constant_speed": self.used_constant_speed, "feasible": self.feasible}


def _neighbours(q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Each segment's predecessor's and successor's value (0 past the ends)."""
    left = np.concatenate(([0.0], q[:-1]))
    right = np.concatenate((q[1:], [0.0]))
    return left, right


def within_limits_durations(planner: MinSnapPlanner, track: Track, limits: VehicleLimits, *,
                            margin: float = DEFAULT_LIMIT_MARGIN,
                            max_iter: int = LIMITS_MAX_ITER, status: Status | None = None
                            ) -> LimitsTimingResult:
    """The fastest durations, segment by segment, whose plan stays within ``margin`` of
    ``limits`` (thrust, tilt, body rates, yaw rate, speed).

    Starts from the fastest feasible constant speed (:func:`fastest_constant_speed`, also the
    fallback: the result is never slower). Each round solves the fixed-time QP (warm), measures
    per segment how much too fast or too slow it is (:func:`segment_ratios`, a power law per
    quantity) and re-times every segment by that ratio. A segment is stretched where it or,
    more weakly, a neighbour breaks a limit (a violation near a gate belongs to both sides: the
    gate speed they share is what is too high), and shrunk (by at most 5 % a round) only where
    it and both neighbours have slack; a segment whose step changes direction has its gain
    halved, which damps the coupling. It stops when no segment breaks the margin and every
    segment is within ``SHRINK_TOLERANCE`` of a limit or next to one that is (converged), or
    at ``max_iter``. Each iterate that the quick check passes is confirmed by the dense
    :func:`~.feasibility.check_feasibility`; the fastest confirmed one is returned.
    ``status`` (optional) is told every probe and round (:data:`Status`).
    """
    lim = margin_limits(limits, margin)
    const = fastest_constant_speed(planner, track, lim, status=status)
    const_lap = float(const.durations_s.sum())
    T = const.durations_s.copy()
    gain = np.ones_like(T)
    last = np.zeros_like(T)
    best_T, best_lap = (const.durations_s, const_lap) if const.feasible else (None, math.inf)
    converged, reason, rounds, stalled = False, f"iteration cap ({max_iter}) reached", 0, 0
    while rounds < max_iter:
        rounds += 1
        if status is not None:
            best = f", best lap {best_lap:.2f} s" if math.isfinite(best_lap) else ""
            status(f"within-limits timing: round {rounds}/{max_iter}{best}")
        sol = planner.solve(track, T)
        q = segment_ratios(sol.trajectory, lim) / LIMITS_TARGET
        lap = float(T.sum())
        if q.max() <= 1.0 / LIMITS_TARGET and lap < best_lap * (1.0 - 1e-4):
            if check_feasibility(sol.trajectory, lim).feasible:
                stalled = 0 if lap < best_lap * (1.0 - STALL_TOLERANCE) else stalled + 1
                best_T, best_lap = T.copy(), lap
            else:  # a peak between the quick check's samples: ask for a little more room
                q = q * 1.01
        left, right = _neighbours(q)
        nearby = np.maximum(np.maximum(left, right), q)
        up = np.maximum(q, np.sqrt(np.maximum(np.maximum(left, right), 0.0)))
        blocked = (q >= 1.0 - SHRINK_TOLERANCE) | (nearby >= 1.0 - SHRINK_TOLERANCE)
        if q.max() <= 1.0 / LIMITS_TARGET and blocked.all() and best_lap <= lap:
            converged = True
            reason = (f"every segment within {SHRINK_TOLERANCE:.0%} of a limit or next to one "
                      "that is, none beyond")
            break
        if stalled >= STALL_ROUNDS:
            converged = True
            reason = f"the lap time improved by < {STALL_TOLERANCE:.1%} in {STALL_ROUNDS} rounds"
            break
        shrink = np.where(np.maximum(left, right) < 1.0, 0.5 * np.log(np.maximum(q, 0.9)), 0.0)
        log_step = np.where(up > 1.0, np.log(np.minimum(up, 1.5)), shrink)
        flipped = np.sign(log_step) * np.sign(last) < 0
        gain = np.where(flipped, gain * 0.5, np.minimum(gain * 1.25, 1.0))
        last = log_step
        T = np.clip(T * np.exp(gain * log_step), MIN_DURATION_S, MAX_DURATION_S)
    if best_T is None:
        return LimitsTimingResult(const.durations_s, margin, rounds, converged,
                                  "no timing met the margin, not even the slowest constant "
                                  f"speed tried ({const.speed_mps:.3g} m/s)", const_lap,
                                  const.speed_mps, const_lap, True, False)
    if best_lap >= const_lap:
        return LimitsTimingResult(const.durations_s, margin, rounds, converged,
                                  f"{reason}; the constant speed {const.speed_mps:.3g} m/s is "
                                  "as fast, kept", const_lap, const.speed_mps, const_lap,
                                  True, True)
    return LimitsTimingResult(best_T, margin, rounds, converged, reason, best_lap,
                              const.speed_mps, const_lap, False, True)
