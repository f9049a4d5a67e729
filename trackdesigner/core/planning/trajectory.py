"""Piecewise polynomial trajectories in the power basis of local segment time.

Segment ``s`` covers absolute time ``[t_s, t_s + durations_s[s]]``; on it the position is
``sum_j coefficients[s, axis, j] * tau**j`` with local time ``tau = t - t_s`` in seconds.
Axes are world x, y, z (metres). Yaw (rad) is a polynomial of the same form per segment.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from math import factorial

import numpy as np
from numpy.typing import ArrayLike

from trackdesigner.core.geometry.types import FloatArray

# Derivative orders by name (mav_trajectory_generation's convention).
POSITION, VELOCITY, ACCELERATION, JERK, SNAP = 0, 1, 2, 3, 4
DERIVATIVE_NAMES = {"position": 0, "velocity": 1, "acceleration": 2, "jerk": 3, "snap": 4}

NO_YAW: FloatArray = np.zeros((0, 0))
"""``Trajectory.yaw_coefficients``' default: no yaw given, the yaw is zero throughout."""
NO_YAW.setflags(write=False)


def falling_factorials(degree: int, order: int) -> FloatArray:
    """``j! / (j - order)!`` for j = 0..degree (zero where j < order), shape (degree+1,)."""
    return np.array([factorial(j) / factorial(j - order) if j >= order else 0.0
                     for j in range(degree + 1)])


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A C^k piecewise polynomial through the gates.

    Attributes:
        durations_s: Segment durations, shape (S,), seconds.
        coefficients: Power-basis coefficients, shape (S, 3, degree+1), local time in seconds.
        gate_times_s: Absolute time of each gate passage in flight order, shape (P,).
        yaw_coefficients: Yaw polynomial per segment, shape (S, degree+1), radians; given as
            ``NO_YAW`` (the default) or None, zeros.
        cost: The optimal value of the planner's objective (integral of the squared derivative).
        pieces: Where the planner made segments of several polynomial pieces: the count per
            segment (the polynomials above are the pieces, ``sum(pieces)`` of them); None: one
            each.
    """

    durations_s: FloatArray
    coefficients: FloatArray
    gate_times_s: FloatArray
    yaw_coefficients: FloatArray = field(default_factory=lambda: NO_YAW)
    cost: float = float("nan")
    pieces: tuple[int, ...] | None = None
    _start_times: FloatArray = field(init=False, repr=False)
    _derivative_tables: dict[int, FloatArray] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        d = np.ascontiguousarray(self.durations_s, dtype=float)
        c = np.ascontiguousarray(self.coefficients, dtype=float)
        if d.ndim != 1 or c.shape[:2] != (d.size, 3) or c.ndim != 3:
            raise ValueError(f"coefficients {c.shape} do not match durations {d.shape}")
        if np.any(d <= 0) or not np.all(np.isfinite(d)):
            raise ValueError("segment durations must be positive and finite")
        yaw: FloatArray | None = self.yaw_coefficients
        if yaw is None or yaw is NO_YAW:
            yaw = np.zeros((d.size, c.shape[2]))
        yaw = np.ascontiguousarray(yaw, dtype=float)
        if yaw.shape != (d.size, c.shape[2]):
            raise ValueError(f"yaw coefficients {yaw.shape} do not match {(d.size, c.shape[2])}")
        for name, arr in (("durations_s", d), ("coefficients", c), ("yaw_coefficients", yaw)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        g = np.array(self.gate_times_s, dtype=float)
        g.setflags(write=False)
        object.__setattr__(self, "gate_times_s", g)
        starts = np.concatenate(([0.0], np.cumsum(d)[:-1]))
        starts.setflags(write=False)
        object.__setattr__(self, "_start_times", starts)
        object.__setattr__(self, "_derivative_tables", {})
        if self.pieces is not None and sum(self.pieces) != d.size:
            raise ValueError(f"pieces {self.pieces} do not add up to {d.size} polynomials")

    @property
    def segment_of_piece(self) -> np.ndarray:
        """The segment each polynomial belongs to, shape (n_segments,) (the identity unless
        ``pieces``)."""
        if self.pieces is None:
            return np.arange(self.n_segments)
        return np.repeat(np.arange(len(self.pieces)), self.pieces)

    @property
    def segment_durations_s(self) -> FloatArray:
        """Duration of every segment (all its pieces), shape (S,), seconds."""
        if self.pieces is None:
            return self.durations_s
        out: FloatArray = np.bincount(self.segment_of_piece,
                                      self.durations_s).astype(np.float64, copy=False)
        return out

    @property
    def segment_starts_s(self) -> FloatArray:
        """Start time of every segment (its first piece), shape (S,), seconds."""
        if self.pieces is None:
            return self._start_times
        out: FloatArray = self._start_times[np.concatenate(([0], np.cumsum(self.pieces)[:-1]))]
        return out

    @property
    def degree(self) -> int:
        return self.coefficients.shape[2] - 1

    @property
    def n_segments(self) -> int:
        return self.durations_s.size

    @property
    def duration_s(self) -> float:
        """Total flight time, seconds."""
        return float(self._start_times[-1] + self.durations_s[-1])

    @property
    def segment_start_times_s(self) -> FloatArray:
        return self._start_times

    def _locate(self, t: ArrayLike) -> tuple[np.ndarray, FloatArray]:
        """Segment index and local time for absolute times (clamped to [0, duration])."""
        tt = np.clip(np.asarray(t, dtype=float), 0.0, self.duration_s)
        seg = np.clip(np.searchsorted(self._start_times, tt, side="right") - 1, 0,
                      self.n_segments - 1)
        return seg, tt - self._start_times[seg]

    def _basis(self, tau: FloatArray, orders: range) -> FloatArray:
        """Rows ``d^k/dtau^k [tau^j]`` for each order k: shape (K, ..., degree+1)."""
        n = self.degree + 1
        powers = tau[..., None] ** np.arange(n)
        out = np.zeros((len(orders), *tau.shape, n))
        for i, k in enumerate(orders):
            out[i, ..., k:] = powers[..., : n - k] * falling_factorials(self.degree, k)[k:]
        return out

    def _table(self, max_order: int) -> FloatArray:
        """Per segment, the power-basis coefficients of derivatives 0..max_order:
        shape (S, degree+1, (max_order+1) * 3), column k*3 + axis, row = power of tau."""
        table = self._derivative_tables.get(max_order)
        if table is None:
            n = self.degree + 1
            table = np.zeros((self.n_segments, n, max_order + 1, 3))
            for k in range(max_order + 1):
                ff = falling_factorials(self.degree, k)[k:]  # d^k tau^j -> ff * tau^(j-k)
                table[:, : n - k, k, :] = np.swapaxes(self.coefficients[:, :, k:] * ff, 1, 2)
            table = table.reshape(self.n_segments, n, -1)
            table.setflags(write=False)
            self._derivative_tables[max_order] = table
        return table

    def evaluate(self, t: ArrayLike, order: int = POSITION) -> FloatArray:
        """The ``order``-th derivative at absolute times ``t`` (any shape): shape (*t.shape, 3)."""
        return self.evaluate_up_to(t, order)[order]

    def evaluate_up_to(self, t: ArrayLike, max_order: int) -> FloatArray:
        """Derivatives 0..max_order at times ``t``: shape (max_order+1, *t.shape, 3).

        Samples are grouped by segment (one small matrix product per segment); with many
        more segments than samples the coefficients are gathered per sample instead."""
        if not 0 <= max_order <= self.degree:
            raise ValueError(f"order must be 0..{self.degree}, got {max_order}")
        tt = np.asarray(t, dtype=float)
        seg, tau = self._locate(tt.ravel())
        powers = np.vander(tau, self.degree + 1, increasing=True)  # (N, n)
        table = self._table(max_order)
        if 4 * self.n_segments > seg.size:
            out = np.einsum("nj,njc->nc", powers, table[seg])
        else:
            out = np.empty((seg.size, table.shape[2]))
            order = np.argsort(seg, kind="stable") if np.any(seg[1:] < seg[:-1]) else None
            seg_sorted = seg if order is None else seg[order]
            bounds = np.searchsorted(seg_sorted, np.arange(self.n_segments + 1))
            p = powers if order is None else powers[order]
            res = out if order is None else np.empty_like(out)
            for s in np.flatnonzero(bounds[1:] > bounds[:-1]):
                lo, hi = bounds[s], bounds[s + 1]
                np.matmul(p[lo:hi], table[s], out=res[lo:hi])
            if order is not None:
                out[order] = res
        out = out.reshape(*tt.shape, max_order + 1, 3)
        return np.moveaxis(out, -2, 0)

    def yaw(self, t: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Yaw (rad) and yaw rate (rad/s) at times ``t``, each of shape ``t.shape``."""
        seg, tau = self._locate(t)
        basis = self._basis(tau, range(2))
        vals = np.einsum("...j,k...j->k...", self.yaw_coefficients[seg], basis)
        return vals[0], vals[1]

    def segment_boundary_values(self, max_order: int) -> tuple[FloatArray, FloatArray]:
        """Derivatives 0..max_order at the start and the end of every segment, each shape
        (S, max_order+1, 3): for checking continuity without sampling ambiguity."""
        n = self.degree + 1
        ends = np.zeros((self.n_segments, max_order + 1, 3))
        starts = np.zeros_like(ends)
        for k in range(max_order + 1):
            ff = falling_factorials(self.degree, k)
            starts[:, k] = self.coefficients[:, :, k] * ff[k]
            powers = self.durations_s[:, None] ** np.clip(np.arange(n) - k, 0, None)
            ends[:, k] = np.einsum("saj,sj->sa", self.coefficients, ff * powers)
        return starts, ends

    def sample(self, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """Times every ``dt_s`` from 0 to the end (inclusive) and positions there, (N,), (N, 3)."""
        n = max(2, int(np.ceil(self.duration_s / dt_s)) + 1)
        t = np.linspace(0.0, self.duration_s, n)
        return t, self.evaluate(t)


def arc_length_m(traj: Trajectory, points_per_segment: int = 16) -> float:
    """Path length (m) by Gauss-Legendre quadrature of the speed on every segment."""
    x, w = np.polynomial.legendre.leggauss(points_per_segment)
    tau = 0.5 * (x + 1.0)
    t = traj.segment_start_times_s[:, None] + tau[None, :] * traj.durations_s[:, None]
    speed = np.linalg.norm(traj.evaluate(t, VELOCITY), axis=-1)
    return float(np.sum(0.5 * w[None, :] * speed * traj.durations_s[:, None]))
