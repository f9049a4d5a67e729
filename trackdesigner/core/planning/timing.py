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

from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg.lapack

from trackdesigner.core.errors import InvalidOptionError, PlanningError
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.planning.layout import fix_in_band
from trackdesigner.core.planning.minsnap import (
    MAX_DURATION_S,
    MIN_DURATION_S,
    MinSnapPlanner,
    Solution,
    check_durations,
)
from trackdesigner.core.track.model import Track

MIN_SEPARATION_M = 1e-3


def duration_derivatives(planner: MinSnapPlanner, track: Track, sol: Solution
                         ) -> tuple[FloatArray, FloatArray]:
    """Gradient (S,) and Hessian (S, S) of the optimal cost with respect to the durations.

    The constraints do not depend on the durations in the Hermite form, so by the envelope
    theorem the gradient is the partial derivative at the optimal end derivatives. The Hessian
    adds the response of the optimum: ``diag(J_TT) - G^T (2 P_ff)^-1 G`` with
    ``G = d(grad_z J)/dT`` over the free variables (active bounds held fixed).
    """
    lay, sys_ = planner.layout(track), sol.system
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


def segment_lengths(track: Track) -> FloatArray:
    """Straight-line length of every segment, shape (S,), metres; refuses coincident points."""
    pts = track.waypoint_positions()
    d = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    close = np.flatnonzero(d < MIN_SEPARATION_M)
    if close.size:
        i = int(close[0])
        off = int(track.start is not None)
        what = (f"passages {i - off + 1} and {i - off + 2}" if i >= off
                else "the start and the first gate")
        raise PlanningError(f"{what} coincide (closer than {MIN_SEPARATION_M} m); "
                            "consecutive points of the course must be apart")
    return d


def constant_speed_durations(track: Track, speed_mps: float) -> FloatArray:
    """Durations at ``speed_mps`` along the straight lines (the paper's assumption); the first
    segment from a start at rest takes twice as long (the mean speed of a uniform
    acceleration from rest to ``speed_mps``)."""
    if not (np.isfinite(speed_mps) and speed_mps > 0):
        raise InvalidOptionError(f"speed must be positive and finite, got {speed_mps}")
    with np.errstate(over="ignore"):  # a tiny speed gives inf, refused just below
        T = segment_lengths(track) / speed_mps
    if track.start is not None:
        T[0] *= 2.0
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
    lo, hi = np.log(MIN_DURATION_S), np.log(MAX_DURATION_S)
    r2m1 = 2 * planner.options.minimize - 1
    theta = np.clip(np.log(T0), lo, hi)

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
        free = ~(((theta <= lo) & (g > 0)) | ((theta >= hi) & (g < 0)))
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
            trial = np.clip(theta + t * step, lo, hi)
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
    n_seg = len(track.passages) - 1 + int(track.start is not None)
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
    T = constant_speed_durations(track, 1.0) if initial_s is None else np.array(initial_s, float)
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
