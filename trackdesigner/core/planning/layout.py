"""Index layout and solver plumbing of the planner's reduced QP.

The variables of :mod:`~trackdesigner.core.planning.minsnap` are end derivatives at the knots.
This module knows where each lives (:class:`Layout`: the banded storage of the Hessian, the
CSC pattern OSQP needs, the maps for the Schur complement; immutable) and keeps what warm
starts carry from one solve to the next (:class:`WarmStart`: the OSQP workspaces, the last
active bounds); ``minsnap`` builds the numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
import osqp
import scipy.sparse as sp

from trackdesigner.core.errors import PlanningError
from trackdesigner.core.geometry.polynomial import hermite_order
from trackdesigner.core.geometry.types import FloatArray

if TYPE_CHECKING:
    from trackdesigner.core.planning.minsnap import PlannerOptions

# OSQP stops at this tolerance; the planner then solves the identified active set exactly and
# verifies it (KKT); if that fails the solve is repeated at OSQP_EPS_FALLBACK.
OSQP_EPS = 1e-6
OSQP_EPS_FALLBACK = 1e-10


@dataclass(frozen=True, eq=False)
class SchurMaps:
    """Index maps for eliminating the unbounded variables (``free``) and handing OSQP the dense
    Schur complement over the bounded ones: positions in the flattened band of its blocks
    (``ff`` banded, ``fb``, ``bb`` dense), the upper-triangle indices ``triu`` in CSC order, the
    CSC ``pattern`` (indptr, indices, shape) and the identity constraint matrix ``A``."""

    free: np.ndarray
    ff: np.ndarray
    fb: np.ndarray
    bb: np.ndarray
    triu: tuple[np.ndarray, np.ndarray]
    pattern: tuple[np.ndarray, np.ndarray, tuple[int, int]]
    A: sp.csc_matrix


@dataclass(frozen=True, eq=False)
class SparseMaps:
    """The whole QP for OSQP: the upper triangle's CSC ``pattern``, each entry's position in
    the flattened band (``band_pos``) and row (``rows``), the bound rows ``A`` (nb, nv)."""

    pattern: tuple[np.ndarray, np.ndarray, tuple[int, int]]
    band_pos: np.ndarray
    rows: np.ndarray
    A: sp.csc_matrix


class OsqpWorkspace:
    """An OSQP solver kept between solves of one structure (set up on the first, then updated
    and warm-started). Mutable; owned by one :class:`WarmStart`."""

    def __init__(self) -> None:
        self.solver: osqp.OSQP | None = None
        self.eps = 0.0

    def solve(self, pattern: tuple[np.ndarray, np.ndarray, tuple[int, int]], px: FloatArray,
              q: FloatArray, A: sp.csc_matrix, lo: FloatArray, hi: FloatArray,
              eps: float = 1e-6) -> tuple[FloatArray, FloatArray, int]:
        """The primal and dual solutions and the iteration count.

        OSQP's own polishing is off (it prints to stdout when no bound is active, even with
        ``verbose=False``); the planner polishes exactly itself on the active set found."""
        solver = self.solver
        if solver is None:
            indptr, indices, shape = pattern
            solver = osqp.OSQP()
            solver.setup(sp.csc_matrix((px, indices, indptr), shape=shape), q, A, lo, hi,
                         verbose=False, eps_abs=eps, eps_rel=eps, scaling=0, polishing=False,
                         max_iter=200_000, warm_starting=True)
            self.solver, self.eps = solver, eps
        else:
            solver.update(Px=px, q=q, l=lo, u=hi)
            if self.eps != eps:
                solver.update_settings(eps_abs=eps, eps_rel=eps)
                self.eps = eps
        res = solver.solve(raise_error=False)
        status = res.info.status
        if status not in ("solved", "solved inaccurate") or res.x is None:
            self.solver = None
            raise PlanningError(f"OSQP could not solve the trajectory QP: {status}")
        return np.asarray(res.x), np.asarray(res.y), int(res.info.iter)


class WarmStart:
    """The mutable part of solving one structure again and again: the OSQP workspaces (whole
    problem and Schur complement) and the last solve's active bounds (positions in
    ``Layout.bounded``, and whether each is at its upper bound)."""

    def __init__(self) -> None:
        self.sparse = OsqpWorkspace()
        self.schur = OsqpWorkspace()
        self.last_active: tuple[np.ndarray, np.ndarray] | None = None


class Layout:
    """Index bookkeeping shared by every solve with the same structure (immutable once built;
    the maps below are computed on first use). The warm-start state of its solves is
    :attr:`warm`, a :class:`WarmStart`.

    Knots: the start (``has_start``: at rest, position given), the gate passages, and the
    hover at the end (``has_end``: at rest, position given, every derivative 1..k zero).

    Slots: knot i owns ``B`` consecutive slots: 3 per shared derivative 0..c, then 3 per
    segment-owned derivative c+1..k at the start and at the end of segment i. A segment touches
    its start knot's block and the shared slots of its end knot: ``L`` consecutive slots. Each
    Hermite value group p (end, derivative) of a segment reads 3 consecutive slots.
    """

    def __init__(self, n_knots: int, has_start: bool, opts: PlannerOptions,
                 has_end: bool = False, free_velocity: tuple[bool, ...] = (),
                 free_position: tuple[bool, ...] = ()) -> None:
        """``free_velocity[i]``: knot ``i`` is a sphere waypoint whose velocity is free (three
        variables, no direction, no minimum speed); other gates fly along their axis.
        ``free_position[i]``: knot ``i`` is a free junction between two pieces of one gate
        segment (its position, velocity and shared derivatives are all variables; it must
        also be in ``free_velocity``)."""
        k, c = hermite_order(opts.degree), opts.continuity
        self.k, self.c, self.K, self.S = k, c, n_knots, n_knots - 1
        self.nh = 2 * (k + 1)
        self.shared = 3 * (c + 1)
        self.B = self.shared + 6 * (k - c)
        self.L = self.B + self.shared
        self.n = self.K * self.B
        S, nh, B = self.S, self.nh, self.B

        slot_of = np.zeros(nh, dtype=int)
        private = np.zeros((nh, 3, 3))
        for m in range(k + 1):
            if m <= c:
                slot_of[m], slot_of[k + 1 + m] = 3 * m, B + 3 * m
            else:
                slot_of[m] = self.shared + 3 * (m - c - 1)
                slot_of[k + 1 + m] = self.shared + 3 * (k - c) + 3 * (m - c - 1)
                private[m] = private[k + 1 + m] = np.eye(3)
        self.private = private
        group_index = (np.arange(S)[:, None, None] * B + slot_of[None, :, None]
                       + np.arange(3)[None, None, :])  # (S, nh, 3) slots

        used = np.zeros((self.K, B), dtype=bool)
        gates = slice(int(has_start), self.K - int(has_end))  # the gate passages' knots
        free = np.zeros(self.K, dtype=bool)
        free[:len(free_velocity)] = free_velocity
        framed = np.zeros(self.K, dtype=bool)
        framed[gates] = True
        framed &= ~free
        used[gates, 3] = True  # speed along the gate axis (a sphere's: velocity x ...)
        used[free, 4:6] = True  # (... y, z: a sphere waypoint's velocity is free)
        used[gates, 6:self.shared] = True  # free shared derivatives 2..c
        loose = np.zeros(self.K, dtype=bool)
        loose[:len(free_position)] = free_position
        used[loose, 0:3] = True  # a junction's position is free
        if opts.within_opening:
            used[framed, 0:2] = True  # in-plane offsets (gates with an opening)
        used[:-1, self.shared:] = True  # segment-owned derivatives
        if has_end:  # at rest at the end: the last segment's own end derivatives c+1..k zero
            used[-2, self.shared + 3 * (k - c):] = False
        # Variables are the used slots, in slot order (which keeps the matrix banded).
        compact = np.full(self.n, -1)
        compact[used.ravel()] = np.arange(int(used.sum()))
        self.nv = int(used.sum())
        self.var_index = compact[group_index]  # (S, nh, 3); -1 where the slot is a constant
        # Hessian blocks come ordered (segment, group p, slot b, group q, slot c).
        rows = np.broadcast_to(self.var_index[:, :, :, None, None], (S, nh, 3, nh, 3)).ravel()
        cols = np.broadcast_to(self.var_index[:, None, None, :, :], (S, nh, 3, nh, 3)).ravel()
        keep = (rows >= 0) & (cols >= 0) & (rows <= cols)
        self.u = u = int((cols[keep] - rows[keep]).max(initial=0))
        self.band_select = np.flatnonzero(keep)
        self.band_flat = (u + rows[keep] - cols[keep]) * self.nv + cols[keep]
        self.band_rows = u + 1
        self.q_select = np.flatnonzero(self.var_index.ravel() >= 0)
        self.q_flat = self.var_index.ravel()[self.q_select]
        self.z_index = np.where(self.var_index >= 0, self.var_index, self.nv)  # nv -> a zero
        self.speed_vars = compact[np.arange(self.K)[used[:, 3] & ~free] * B + 3]
        plane = np.arange(self.K)[used[:, 0] & ~loose]
        self.plane_vars = compact[np.stack([plane * B, plane * B + 1], axis=1).ravel()]
        self.plane_knot = np.repeat(plane, 2)
        self.plane_axis = np.tile([0, 1], plane.size)
        self.bounded = np.concatenate([self.speed_vars, self.plane_vars])
        self.bounded_order = np.argsort(self.bounded)
        self.bounded_sorted = self.bounded[self.bounded_order]
        self.warm = WarmStart()

    def band_position(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Flat index into the band of the entry (i, j) (symmetric); ``u1 * nv`` (a zero
        appended after the band) where it lies outside the band."""
        lo, hi = np.minimum(i, j), np.maximum(i, j)
        inside = hi - lo <= self.u
        return np.where(inside, (self.u + lo - hi) * self.nv + hi, self.band_rows * self.nv)

    @cached_property
    def schur_maps(self) -> SchurMaps:
        """Index maps for eliminating the unbounded variables (computed once)."""
        b = self.bounded
        f = np.setdiff1d(np.arange(self.nv), b)
        o, jj = np.meshgrid(np.arange(self.band_rows), np.arange(f.size), indexing="ij")
        ii = jj - self.u + o
        ff = np.where(ii >= 0, self.band_position(f[np.clip(ii, 0, None)], f[jj]),
                      self.band_rows * self.nv)
        iu, ju = np.triu_indices(b.size)
        order = np.lexsort((iu, ju))  # CSC order: by column, then row
        iu, ju = iu[order], ju[order]
        indptr = np.concatenate(([0], np.cumsum(np.bincount(ju, minlength=b.size))))
        return SchurMaps(free=f, ff=ff, fb=self.band_position(f[:, None], b[None, :]),
                         bb=self.band_position(b[:, None], b[None, :]), triu=(iu, ju),
                         pattern=(indptr, iu, (b.size, b.size)),
                         A=sp.identity(b.size, format="csc"))

    @cached_property
    def sparse_maps(self) -> SparseMaps:
        """The maps of the whole QP for OSQP (computed once)."""
        indptr, indices, band_pos = self.csc_pattern()
        nb = self.bounded.size
        A = sp.csc_matrix((np.ones(nb), (np.arange(nb), self.bounded)), shape=(nb, self.nv))
        rows = band_pos % self.nv - self.u + band_pos // self.nv
        return SparseMaps(pattern=(indptr, indices, (self.nv, self.nv)), band_pos=band_pos,
                          rows=rows, A=A)

    def csc_pattern(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """CSC pattern (indptr, indices) of the upper triangle and the position of each of its
        entries in the flattened band."""
        cols = self.band_flat % self.nv
        rows = cols - self.u + self.band_flat // self.nv
        key = np.unique(cols * self.nv + rows)
        cc, rr = np.divmod(key, self.nv)
        indptr = np.concatenate(([0], np.cumsum(np.bincount(cc, minlength=self.nv))))
        return indptr, rr, (self.u + rr - cc) * self.nv + cc


def band_matvec(lay: Layout, ab: FloatArray, x: FloatArray) -> FloatArray:
    """P @ x for the symmetric matrix P in LAPACK upper band storage."""
    u = lay.u
    y = ab[-1] * x
    for k in range(1, u + 1):
        band = ab[u - k, k:]  # P[i, i + k]
        y[:-k] += band * x[k:]
        y[k:] += band * x[:-k]
    return y


def fix_in_band(lay: Layout, ab: FloatArray, fixed: np.ndarray) -> FloatArray:
    """Copy of the band with the ``fixed`` variables (bool mask) decoupled: their rows and
    columns zero, their diagonal one."""
    out = ab.copy()
    cols = np.broadcast_to(np.arange(lay.nv), ab.shape)
    rows = np.clip(cols - lay.u + np.arange(lay.band_rows)[:, None], 0, None)
    out[fixed[cols] | fixed[rows]] = 0.0
    out[-1, fixed] = 1.0
    return out
