"""Minimum-derivative trajectories through the gates: the fixed-time stage (paper IV-A).

The QP of the paper (eq. 4-12) is solved in its reduced form. Every segment of odd degree
``2k+1`` is written through its end derivatives 0..k (Hermite form), on time normalised to
[0, 1]. The variables are those end derivatives at the knots (start pose and gate passages):

* derivatives 0..c (``continuity``) are shared by the two segments meeting at a knot, so the
  continuity constraints (eq. 10-11) hold by construction; derivatives c+1..k belong to one
  segment end;
* a gate's position is a constant (eq. 9) or, ``within_opening``, the centre plus two bounded
  in-plane offsets (the paper's "nonzero acceptable radius" as inequalities);
* a gate's velocity is ``s * axis`` with one scalar speed ``s`` (the direction constraint of
  eq. 12, eliminated by substitution), bounded below by ``min_gate_speed_mps``;
* a start pose is at rest: position given, derivatives 1..c zero;
* the hover at the end (``hover``: a braking segment after the last passage to
  :func:`hover_point`) is at rest: position given, derivatives 1..k zero.

The cost is block-banded in these variables. With no active inequality it is an unconstrained
quadratic solved by a banded Cholesky factorisation (LAPACK pbtrf via scipy); with inequalities it
goes to OSQP, whose workspace is kept and warm-started for the next solve of the same structure.
A vanishing tie-break (``TIE_BREAK`` times the lower derivatives' cost) makes the minimiser unique
where the problem alone is not (a degree-5 snap spline through two gates); it moves the cost by
less than 1e-9 relative.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import scipy.linalg
import scipy.linalg.lapack
import scipy.optimize
import scipy.sparse as sp

from trackdesigner.core.errors import InvalidOptionError, PlanningError
from trackdesigner.core.geometry.polynomial import (
    hermite_cost_matrix,
    hermite_order,
    hermite_to_power,
)
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.planning.layout import (
    OSQP_EPS,
    OSQP_EPS_FALLBACK,
    Layout,
    band_matvec,
    fix_in_band,
)
from trackdesigner.core.planning.trajectory import (
    ACCELERATION,
    DERIVATIVE_NAMES,
    NO_YAW,
    SNAP,
    Trajectory,
)
from trackdesigner.core.planning.yaw import forward_yaw_coefficients
from trackdesigner.core.track.model import (
    Track,
    clear_of_bounds,
    with_effective_start,
)

TIE_BREAK = 1e-9
MIN_DURATION_S = 0.01
MAX_DURATION_S = 1000.0
SUPPORTED_DEGREES = (3, 5, 7, 9)
SCHUR_MAX_BOUNDED = 400
HOVER_MIN_M = 4.0  # the hover is at least this far past the last gate ...
HOVER_SIZES = 4.0  # ... and at least this many times its opening's larger side


def exit_direction(track: Track) -> FloatArray:
    """Unit direction in which the flight leaves the last passage, shape (3,): a rectangular
    gate's axis; for a sphere waypoint the direction from the point before it (the previous
    passage, or the start) to it (its own local x if they coincide)."""
    last = track.gates[track.passages[-1]]
    if not last.is_sphere:
        return last.axis
    pts = with_effective_start(track).waypoint_positions()
    d = pts[-1] - pts[-2]
    n = float(np.linalg.norm(d))
    return d / n if n > 1e-9 else last.axis


def hover_point(track: Track) -> FloatArray:
    """Where the flight comes to rest after the last passage, shape (3,), metres: along
    :func:`exit_direction`, ``max(HOVER_MIN_M, HOVER_SIZES x the opening's larger side)`` past
    the last gate's centre (a sphere: its diameter), at least ``EFFECTIVE_START_MIN_Z_M`` above
    the ground and ``EFFECTIVE_START_ARENA_MARGIN_M`` inside an arena (the start's rule)."""
    last = track.gates[track.passages[-1]]
    side = 2.0 * float(last.radius_m or 0.0) if last.is_sphere else max(last.width_m,
                                                                        last.height_m)
    return clear_of_bounds(
        track, last.center + max(HOVER_MIN_M, HOVER_SIZES * side) * exit_direction(track))


def knot_positions(track: Track, hover: bool = False) -> FloatArray:
    """The QP's knots: the start (if any), every passage's gate centre and, with ``hover``,
    the :func:`hover_point`; shape (K, 3), metres."""
    pts = track.waypoint_positions()
    return np.vstack([pts, hover_point(track)[None]]) if hover else pts


def free_velocity_knots(track: Track) -> tuple[bool, ...]:
    """Per knot (the start, if any, then the passages): True where the knot is a sphere
    waypoint, passed at its centre with any velocity (no direction, no minimum speed)."""
    return ((False,) if track.start is not None else ()) + track.passage_spheres


def expand_knots(free_velocity: tuple[bool, ...], pieces: tuple[int, ...]
                 ) -> tuple[np.ndarray, np.ndarray, tuple[bool, ...], tuple[bool, ...]]:
    """The knots with ``pieces[s] - 1`` free junctions inside every segment ``s``.

    ``free_velocity`` is per given knot (the start, the passages; not the hover), ``pieces``
    per segment (the hover's included). Returns, per expanded piece, its segment and its
    index within it (shapes (N,)), and per expanded knot (not the hover) the free-velocity
    and junction flags."""
    n_seg = len(pieces)
    base = list(free_velocity) + [False] * (n_seg + 1 - len(free_velocity))
    free: list[bool] = []
    loose: list[bool] = []
    for s in range(n_seg):
        free.append(base[s])
        loose.append(False)
        free += [True] * (pieces[s] - 1)
        loose += [True] * (pieces[s] - 1)
    free.append(base[n_seg])
    loose.append(False)
    keep = len(free) - (n_seg + 1 - len(free_velocity))  # drop the hover knot's entry
    seg = np.repeat(np.arange(n_seg), pieces)
    within = np.concatenate([np.arange(k) for k in pieces]) if n_seg else np.zeros(0, int)
    return seg, within, tuple(free[:keep]), tuple(loose[:keep])


def _junction_positions(pts: FloatArray, pieces: tuple[int, ...], hover: bool) -> FloatArray:
    """Knot positions (N+1, 3) with the junctions of ``pieces`` placed on the straight line
    between their segment's ends (their reference: the junction's position is a variable)."""
    out = [pts[0][None]]
    for s, k in enumerate(pieces):
        f = (np.arange(1, k + 1) / k)[:, None]
        out.append((1.0 - f) * pts[s] + f * pts[s + 1])
    return np.vstack(out)


def segment_count(track: Track, hover: bool = False) -> int:
    """Segments of ``track`` as given (its start, if any), plus the hover's with ``hover``."""
    return len(track.passages) - 1 + int(track.start is not None) + int(hover)


def planned_course(track: Track, n_segments: int, hover: bool = False) -> Track:
    """The track that ``n_segments`` durations belong to: ``track`` as given, or, for a track
    without a start pose and one duration more, the track from its
    :func:`~trackdesigner.core.track.model.effective_start` (what the pipeline plans)."""
    if track.start is None and n_segments == segment_count(track, hover) + 1:
        return with_effective_start(track)
    return track


MIN_GATE_SPEED_MPS = 0.1
"""Default lower bound of the speed along a gate's axis, m/s (the plan may pass slowly; where
that leaves a pass that only touches the gate's plane, the pipeline plans again with
:data:`~.pipeline.PASS_RETRY_SPEEDS_MPS`)."""


@dataclass(frozen=True)
class PlannerOptions:
    """Options of the fixed-time stage.

    Attributes:
        degree: Polynomial degree per segment (odd: 3, 5, 7, 9; the paper uses 5).
        minimize: Derivative order whose squared integral is minimised (2 acceleration,
            3 jerk, 4 snap).
        continuity: Highest derivative continuous across junctions (2 = acceleration, the
            paper's; at most (degree - 1) / 2).
        within_opening: Let the trajectory pass anywhere in the central ``opening_fraction``
            of each gate's opening instead of exactly through its centre.
        opening_fraction: Usable fraction of width and height with ``within_opening``.
        min_gate_speed_mps: Lower bound of the speed along each gate's axis (> 0: positive;
            default ``MIN_GATE_SPEED_MPS``).
        yaw: ``"forward"``: psi = atan2(vy, vx), unwrapped; ``"zero"``: psi = 0 (the paper).
        hover: End at rest: a last segment brakes from the last passage to the
            :func:`hover_point` (position given, velocity and every higher derivative zero);
            False: the trajectory ends at the last passage, at speed (the paper).
    """

    degree: int = 5
    minimize: int = SNAP
    continuity: int = ACCELERATION
    within_opening: bool = False
    opening_fraction: float = 0.5
    min_gate_speed_mps: float = MIN_GATE_SPEED_MPS
    yaw: Literal["forward", "zero"] = "forward"
    hover: bool = False

    def __post_init__(self) -> None:
        if self.degree not in SUPPORTED_DEGREES:
            raise InvalidOptionError(
                f"degree must be one of {SUPPORTED_DEGREES}, got {self.degree}")
        if isinstance(self.minimize, str):
            if self.minimize not in DERIVATIVE_NAMES:
                raise InvalidOptionError(f"unknown derivative {self.minimize!r}")
            object.__setattr__(self, "minimize", DERIVATIVE_NAMES[self.minimize])
        if not 1 <= self.minimize < self.degree:
            raise InvalidOptionError(
                f"minimize must be a derivative order 1..{self.degree - 1} for degree "
                f"{self.degree}, got {self.minimize}")
        k = hermite_order(self.degree)
        if not 1 <= self.continuity <= k:
            raise InvalidOptionError(
                f"continuity must be 1..{k} for degree {self.degree}, got {self.continuity}")
        if not 0.0 <= self.opening_fraction <= 1.0:
            raise InvalidOptionError(
                f"opening_fraction must be in [0, 1], got {self.opening_fraction}")
        if not (np.isfinite(self.min_gate_speed_mps) and self.min_gate_speed_mps > 0.0):
            raise InvalidOptionError(
                f"min_gate_speed_mps must be positive, got {self.min_gate_speed_mps}")
        if not isinstance(self.hover, bool):
            raise InvalidOptionError(f"hover must be true or false, got {self.hover!r}")
        if self.yaw not in ("forward", "zero"):
            raise InvalidOptionError(f"yaw must be 'forward' or 'zero', got {self.yaw!r}")


@dataclass(frozen=True, eq=False)
class Solution:
    """Result of one fixed-time solve.

    Attributes:
        trajectory: The piecewise polynomial (yaw included).
        cost: Integral of the squared ``minimize``-th derivative over all segments and axes.
        method: ``"banded"`` (direct solve, no active inequality), ``"osqp"``, or
            ``"active-set"`` (the previous solve's active bounds, verified optimal by the KKT
            conditions: a warm re-solve without OSQP).
        hermite: End derivatives (real time) per segment, shape (S, 2k+2, 3): index p < k+1 is
            derivative p at the start, k+1+p derivative p at the end.
        active_bounds: Variable slots whose inequality is active at the optimum.
        solver_iterations: OSQP iterations (0 for the direct solve).
    """

    trajectory: Trajectory
    cost: float
    method: str
    hermite: FloatArray
    z: FloatArray = field(repr=False)
    active_bounds: np.ndarray = field(repr=False)
    solver_iterations: int = 0
    system: QPSystem | None = field(default=None, repr=False)


@dataclass(frozen=True, eq=False)
class HalfSpaces:
    """Linear inequality rows on the position: ``normal[i] . p(tau[i]) >= offset[i]`` on
    segment ``segment[i]`` at normalised time ``tau[i]`` in [0, 1] (world frame, metres).

    What the clearance repair adds to the QP (:mod:`~.repair`): a half-space that keeps one
    sample of the path off one body. Normalised time keeps a row meaningful when the
    segment's duration changes. Shapes (R,), (R,), (R, 3), (R,)."""

    segment: np.ndarray
    tau: FloatArray
    normal: FloatArray
    offset: FloatArray

    @property
    def size(self) -> int:
        return int(self.segment.size)

    @staticmethod
    def empty() -> HalfSpaces:
        return HalfSpaces(np.zeros(0, dtype=int), np.zeros(0), np.zeros((0, 3)), np.zeros(0))

    @staticmethod
    def concat(parts: list[HalfSpaces]) -> HalfSpaces:
        """All ``parts``' rows, in order (no parts: none)."""
        if not parts:
            return HalfSpaces.empty()
        return HalfSpaces(np.concatenate([p.segment for p in parts]),
                          np.concatenate([p.tau for p in parts]),
                          np.concatenate([p.normal for p in parts]),
                          np.concatenate([p.offset for p in parts]))

    def joined(self, other: HalfSpaces) -> HalfSpaces:
        return HalfSpaces.concat([self, other])


@dataclass(frozen=True, eq=False)
class QPSystem:
    """One assembled fixed-time problem (what the time optimiser differentiates): the Hermite
    maps, the constants and the scaled banded system of the reduced QP."""

    T: FloatArray  # (S,) durations
    M: FloatArray  # (S, nh, 3, 3) slot -> Hermite value maps
    e: FloatArray  # (S, nh, 3) constant Hermite values
    ab: FloatArray  # (u+1, nv) upper band of the Hessian (LAPACK storage)
    q: FloatArray  # (nv,) linear term: cost = z P z + 2 q z + const
    half: FloatArray  # (K, 2) in-plane half extents


class MinSnapPlanner:
    """Fixed-time minimum-derivative solver. It keeps its index layouts and OSQP workspaces
    between solves of the same structure, so the designer's drag loop and the time optimiser
    re-solve through one instance with warm starts. Not thread-safe: one instance per thread
    (its results, frozen, may be shared freely)."""

    def __init__(self, options: PlannerOptions | None = None) -> None:
        self.options = options or PlannerOptions()
        self._layouts: dict[tuple[int, bool, tuple[bool, ...], tuple[bool, ...]], Layout] = {}
        # The last (track, segment count) -> planned course: a start-less track re-solved many
        # times (the time optimiser, a drag) builds its effective-start track once.
        self._course: tuple[Track, int, Track] | None = None
        o = self.options
        h = hermite_cost_matrix(o.degree, o.minimize).copy()
        for lower in range(1, o.minimize):
            h += TIE_BREAK * hermite_cost_matrix(o.degree, lower)
        self._h_solve = h
        self._h_cost = hermite_cost_matrix(o.degree, o.minimize)
        k = hermite_order(o.degree)
        self._expo = np.concatenate([np.arange(k + 1), np.arange(k + 1)]).astype(float)
        self._well_posed: MinSnapPlanner | None = None

    def well_posed(self) -> MinSnapPlanner:
        """This planner, or (kept) one minimising derivative ``continuity + 1`` where
        ``minimize`` is higher: what free velocities (sphere waypoints, the junctions of
        :meth:`solve`'s ``pieces``) need (see :meth:`for_track`)."""
        o = self.options
        if o.minimize <= o.continuity + 1:
            return self
        if self._well_posed is None:
            self._well_posed = MinSnapPlanner(replace(o, minimize=o.continuity + 1))
        return self._well_posed

    def for_track(self, track: Track) -> MinSnapPlanner:
        """The planner to plan ``track`` with: this one, or, where the track has sphere
        waypoints and ``minimize > continuity + 1``, one (kept) that minimises derivative
        ``continuity + 1`` instead.

        A sphere waypoint's velocity is free, and then the paper's cost is degenerate: every
        piecewise polynomial of degree ``minimize - 1`` with ``continuity`` continuous
        derivatives has zero cost, and for the paper's quintics (C2, snap) such splines (C2
        cubics) pass through any points. The solver picks one whose velocities grow
        geometrically along the course (a 49 km lap on the 7-waypoint UZH arena).
        Minimising derivative ``continuity + 1`` leaves only single polynomials in the null
        space, which do not pass through the waypoints: the problem is well posed again
        (jerk for the paper's quintics)."""
        return self.well_posed() if any(track.passage_spheres) else self

    def layout(self, track: Track, pieces: tuple[int, ...] | None = None) -> Layout:
        """The index layout of ``track`` (its start if any, its passages, the hover with the
        option ``hover``; with ``pieces``, that many pieces per segment joined at free
        junctions), kept per structure."""
        hover = self.options.hover
        n_knots = len(track.passages) + int(track.start is not None) + int(hover)
        if n_knots < 2:
            raise PlanningError(
                "a trajectory needs at least two points: add a gate or a start pose")
        free = free_velocity_knots(track)
        loose: tuple[bool, ...] = ()
        if pieces is not None:
            _, _, free, loose = expand_knots(free, pieces)
            n_knots = len(free) + int(hover)
        key = (n_knots, track.start is not None, free, loose)  # hover: the planner's option
        lay = self._layouts.get(key)
        if lay is None:
            if len(self._layouts) > 16:
                self._layouts.clear()
            lay = self._layouts[key] = Layout(n_knots, track.start is not None, self.options,
                                              hover, free, loose)
        return lay

    def segment_weights(self, durations: FloatArray, deriv: int = 0) -> FloatArray:
        """``d^deriv/dT^deriv`` of each segment's weight ``T^(1-2r) S(T) H S(T)``, (S, nh, nh).

        The cost of a segment is ``sum_axes h^T W h`` for its real-time end derivatives h."""
        r = self.options.minimize
        p = 1.0 - 2 * r + self._expo[:, None] + self._expo[None, :]
        coef = np.ones_like(p)
        for i in range(deriv):
            coef = coef * (p - i)
        tp = durations[:, None] ** self._expo[None, :]  # (S, nh)
        scale = durations ** (1.0 - 2 * r - deriv)
        weight = scale[:, None, None] * tp[:, :, None] * tp[:, None, :]
        return (coef * self._h_solve)[None] * weight

    def _planned_course(self, track: Track, n_segments: int) -> Track:
        """:func:`planned_course`, kept for the last track given (compared by identity)."""
        last = self._course
        if last is not None and last[0] is track and last[1] == n_segments:
            return last[2]
        course = planned_course(track, n_segments, self.options.hover)
        self._course = (track, n_segments, course)
        return course

    def _assemble(self, track: Track, lay: Layout, T: FloatArray,
                  pieces: tuple[int, ...] | None = None) -> QPSystem:
        o, k, c = self.options, lay.k, lay.c
        off = int(track.start is not None)
        pts = knot_positions(track, o.hover)
        free_t = free_velocity_knots(track)
        if pieces is None:
            gates: slice | np.ndarray = slice(off, off + len(track.passages))
            free, loose = np.array(free_t, dtype=bool), np.zeros(0, dtype=bool)
        else:
            _, _, free_x, loose_x = expand_knots(free_t, pieces)
            pts = _junction_positions(pts, pieces, o.hover)
            gates = np.flatnonzero(~np.array(loose_x))[off:off + len(track.passages)]
            free, loose = np.array(free_x, dtype=bool), np.array(loose_x, dtype=bool)
        rot = track.gate_rotations[track.passage_array]  # (P, 3, 3)
        G = np.zeros((lay.K, c + 1, 3, 3))
        G[gates, 1, :, 0] = rot[:, :, 0]
        if free.any():
            G[np.flatnonzero(free), 1] = np.eye(3)  # a sphere waypoint: the velocity itself
        G[gates, 2:] = np.eye(3)
        if loose.any():
            G[np.flatnonzero(loose), 0] = np.eye(3)  # a junction: the position offset ...
            G[np.flatnonzero(loose), 2:] = np.eye(3)  # ... and its shared derivatives
        half = np.zeros((lay.K, 2))
        if o.within_opening:
            G[gates, 0, :, 0:2] = rot[:, :, 1:3]
            half[gates] = 0.5 * o.opening_fraction * track.gate_sizes[track.passage_array]
        M = np.broadcast_to(lay.private, (lay.S, *lay.private.shape)).copy()
        M[:, :c + 1] = G[:-1]
        M[:, k + 1:k + 2 + c] = G[1:]
        e = np.zeros((lay.S, lay.nh, 3))
        e[:, 0], e[:, k + 1] = pts[:-1], pts[1:]

        W = self.segment_weights(T)
        X = np.swapaxes(M, 1, 2).reshape(lay.S, 3, lay.nh * 3)  # (S, axis, (group, slot))
        MtM = np.matmul(np.swapaxes(X, 1, 2), X).reshape(lay.S, lay.nh, 3, lay.nh, 3)
        blocks = (W[:, :, None, :, None] * MtM).ravel()
        # (np.bincount with weights gives float64; .astype without a copy says so to mypy)
        ab = np.bincount(lay.band_flat, blocks[lay.band_select],
                         minlength=lay.band_rows * lay.nv).astype(np.float64, copy=False)
        ab = ab.reshape(lay.band_rows, lay.nv)
        ql = np.matmul(np.swapaxes(M, -1, -2), np.matmul(W, e)[..., None])  # (S, nh, 3, 1)
        q = np.bincount(lay.q_flat, ql.ravel()[lay.q_select],
                        minlength=lay.nv).astype(np.float64, copy=False)
        return QPSystem(T, M, e, ab, q, half)

    def solve(self, track: Track, durations_s: FloatArray, *, yaw: bool = True,
              speed_bounds: bool = True, rows: HalfSpaces | None = None,
              pieces: tuple[int, ...] | None = None) -> Solution:
        """Optimal trajectory for fixed segment ``durations_s`` (shape (S,), seconds).

        ``yaw=False`` skips the yaw post-processing and ``speed_bounds=False`` ignores the
        minimum gate speed (both for the time optimiser's inner solves). ``rows``: half-spaces
        the path must keep (the clearance repair's; method ``"rows"``). ``pieces``: per
        segment, the polynomial pieces it is made of, joined at free junctions (equal shares of
        its duration); the trajectory then has ``sum(pieces)`` pieces and knows which segment
        each belongs to (``Trajectory.pieces``).

        A track without a start pose begins free at its first passage with
        ``segment_count(track, hover)`` durations, and at rest at its
        :func:`~trackdesigner.core.track.model.effective_start` (before gate 1: what
        :func:`~.pipeline.plan_trajectory` plans) with one more (:func:`planned_course`)."""
        T = np.asarray(durations_s, dtype=float)
        track = self._planned_course(track, T.size if T.ndim == 1 else -1)
        if pieces is not None and all(k == 1 for k in pieces):
            pieces = None
        if pieces is None:
            lay = self.layout(track)
            check_durations(T, lay.S)
        else:
            check_durations(T, segment_count(track, self.options.hover))
            if len(pieces) != T.size or min(pieces) < 1:
                raise InvalidOptionError(f"pieces must give a count >= 1 for each of the "
                                         f"{T.size} segments, got {pieces}")
            lay = self.layout(track, pieces)
            T = np.repeat(T / np.array(pieces), pieces)
        sys_ = self._assemble(track, lay, T, pieces)
        method, iters, active = "banded", 0, np.zeros(0, dtype=int)
        z = None
        if rows is not None and rows.size:
            n_seg = len(pieces) if pieces is not None else lay.S
            if np.any(rows.segment >= n_seg) or np.any(rows.segment < 0):
                raise InvalidOptionError("a half-space row names a segment the track lacks")
            z, iters = self._solve_rows(lay, sys_, _rows_on_pieces(rows, pieces), speed_bounds)
            return self._finish(track, lay, sys_, z, "rows", iters, active, yaw, pieces)
        if pieces is not None:  # junctions have no bounds: the rows' solver does the rest
            z, iters = self._solve_rows(lay, sys_, HalfSpaces.empty(), speed_bounds)
            return self._finish(track, lay, sys_, z, "rows", iters, active, yaw, pieces)
        if not self.options.within_opening:
            _, z, info = scipy.linalg.lapack.dpbsv(sys_.ab, -sys_.q, lower=0)
            if info != 0:
                raise PlanningError("the cost matrix is not positive definite "
                                    "(coincident gates or extreme durations?)")
            if speed_bounds and np.any(
                    z[lay.speed_vars] < self.options.min_gate_speed_mps * (1 - 1e-9)):
                z = None  # a speed bound is active: the inequality-constrained QP decides
        if z is None:
            z, iters, active = self._solve_osqp(lay, sys_)
            method = "osqp" if iters > 0 else "active-set"
        if not np.all(np.isfinite(z)):
            raise PlanningError("the solver returned non-finite values")
        return self._finish(track, lay, sys_, z, method, iters, active, yaw)

    def row_matrix(self, lay: Layout, sys_: QPSystem, rows: HalfSpaces
                   ) -> tuple[FloatArray, FloatArray]:
        """``normal . p(tau)`` of every row as ``A @ z + const``: A (R, nv), const (R,).

        p(tau) on segment s is ``sum_j w_j(tau) T_s^e_j h_sj`` (Hermite basis w, end
        derivatives h = M zz + e in real time), linear in the slot values zz = z[z_index]."""
        if not rows.size:
            return np.zeros((0, lay.nv)), np.zeros(0)
        n = self.options.degree + 1
        w = (rows.tau[:, None] ** np.arange(n)) @ hermite_to_power(self.options.degree)
        s = rows.segment
        w = w * sys_.T[s, None] ** self._expo  # (R, nh)
        nm = np.einsum("ra,rjab->rjb", rows.normal, sys_.M[s])  # (R, nh, 3)
        coef = (w[:, :, None] * nm).reshape(rows.size, -1)
        const = np.einsum("rj,rja,ra->r", w, sys_.e[s], rows.normal)
        idx = lay.z_index[s].reshape(rows.size, -1)
        A = sp.coo_matrix((coef.ravel(), (np.repeat(np.arange(rows.size), idx.shape[1]),
                                          idx.ravel())), shape=(rows.size, lay.nv + 1))
        return A.toarray()[:, :-1], const  # (toarray sums the duplicates)

    def _solve_rows(self, lay: Layout, sys_: QPSystem, rows: HalfSpaces, speed_bounds: bool
                    ) -> tuple[FloatArray, int]:
        """The QP with the variable bounds and the half-space ``rows``, solved exactly as a
        least-distance problem by non-negative least squares (Lawson & Hanson, "Solving Least
        Squares Problems", ch. 23; scipy's NNLS).

        With the Jacobi-scaled cost ``1/2 w'Hw + g'w``, ``H = L L'`` (banded Cholesky) and
        ``y = L'w + L^-1 g``,
        the constraints ``C w >= d`` become ``G y >= h`` (``G = C L^-T``) and the cost
        ``|y|^2 / 2``: the point of the polyhedron nearest the origin, which NNLS finds by an
        active-set method (finite, no tolerance to tune; OSQP took thousands of iterations on
        these ill-conditioned snap costs). A zero NNLS residual means no point: infeasible."""
        diag = sys_.ab[-1]
        if not (np.all(np.isfinite(diag)) and np.all(diag > 0)):
            raise PlanningError("degenerate cost: check for coincident gates or extreme durations")
        d = 1.0 / np.sqrt(diag)
        u = lay.u
        # The scaled Hessian D H D in the same upper band storage, factorised banded
        # (H = U'U, U upper banded: O(n u^2), and every solve with U below is banded too).
        cols = np.arange(lay.nv)
        rows_of = cols[None, :] - u + np.arange(u + 1)[:, None]  # row index of band entries
        ab = sys_.ab * d[np.clip(rows_of, 0, lay.nv - 1)] * d[None, :]
        try:
            U = scipy.linalg.cholesky_banded(ab, lower=False)
        except np.linalg.LinAlgError:
            raise PlanningError("the cost matrix is not positive definite") from None

        def solve_ut(b: FloatArray) -> FloatArray:  # U' x = b (x = L^-1 b with L = U')
            x, info = scipy.linalg.lapack.dtbtrs(U, b, uplo="U", trans="T")
            if info != 0:
                raise PlanningError("the cost matrix is singular")
            return np.asarray(x)

        def solve_u(b: FloatArray) -> FloatArray:  # U x = b
            x, info = scipy.linalg.lapack.dtbtrs(U, b, uplo="U", trans="N")
            if info != 0:
                raise PlanningError("the cost matrix is singular")
            return np.asarray(x)
        lo, hi = self._variable_bounds(lay, sys_, speed_bounds)
        A_rows, const = self.row_matrix(lay, sys_, rows)
        C_parts, d_parts = [A_rows * d[None, :]], [rows.offset - const]
        for sign, bound in ((1.0, lo), (-1.0, hi)):
            fin = np.isfinite(bound)
            if fin.any():
                B = np.zeros((int(fin.sum()), lay.nv))
                B[np.arange(B.shape[0]), lay.bounded[fin]] = sign * d[lay.bounded[fin]]
                C_parts.append(B)
                d_parts.append(sign * bound[fin])
        C, dv = np.vstack(C_parts), np.concatenate(d_parts)
        ug = solve_ut((sys_.q * d)[:, None])[:, 0]  # L^-1 g
        if not C.shape[0]:  # nothing bounds it: the unconstrained optimum y = 0
            w = solve_u(-ug[:, None])[:, 0]
            return w * d, 0
        # A row at a fixed point (a start at rest, a gate's centre) has nothing to move: it
        # is dropped (the clearance check still reports a contact there).
        keep = np.abs(C).max(axis=1) > 1e-12 * max(1.0, float(np.abs(C).max()))
        C, dv = C[keep], dv[keep]
        G = solve_ut(np.ascontiguousarray(C.T)).T  # C L^-T
        h = dv + G @ ug
        scale = 1.0 / np.maximum(np.linalg.norm(G, axis=1), 1e-300)
        G, h = G * scale[:, None], h * scale
        E = np.vstack([G.T, h[None, :]])
        f = np.zeros(E.shape[0])
        f[-1] = 1.0
        sol, _ = scipy.optimize.nnls(E, f, maxiter=50 * E.shape[1])
        r = E @ sol - f
        if abs(r[-1]) < 1e-10:
            raise PlanningError("no path keeps the required clearance (infeasible rows)")
        y = -r[:-1] / r[-1]
        w = solve_u((y - ug)[:, None])[:, 0]
        # NNLS's residual does not always reveal an infeasible set; the rows themselves do.
        slack = C @ w - dv
        if np.any(slack < -1e-6 * (1.0 + np.abs(dv))):
            raise PlanningError("no path keeps the required clearance (infeasible rows)")
        return w * d, int(np.count_nonzero(sol))

    def _variable_bounds(self, lay: Layout, sys_: QPSystem, speed_bounds: bool
                         ) -> tuple[FloatArray, FloatArray]:
        """Bounds (lo, hi) of ``lay.bounded``: the gate speeds' minimum (unless not
        ``speed_bounds``), then the in-plane offsets' half extents."""
        ns = lay.speed_vars.size
        lo = np.full(lay.bounded.size, -np.inf)
        hi = np.full(lay.bounded.size, np.inf)
        if speed_bounds:
            lo[:ns] = self.options.min_gate_speed_mps
        hp = sys_.half[lay.plane_knot, lay.plane_axis]
        lo[ns:], hi[ns:] = -hp, hp
        return lo, hi

    def _solve_osqp(self, lay: Layout, sys_: QPSystem) -> tuple[FloatArray, int, np.ndarray]:
        """Solve with the bounds (gate speeds, in-plane offsets) by OSQP.

        Up to ``SCHUR_MAX_BOUNDED`` bounded variables, the unbounded ones are eliminated first
        (a banded solve) and OSQP sees only the dense Schur complement with box constraints;
        on the ill-conditioned degree-5 snap problems this converges in ~100 iterations where
        the full problem took thousands. Larger problems go to OSQP whole and sparse. Variables
        are Jacobi-scaled; OSQP's own Ruiz scaling is off (it slowed convergence a hundredfold).
        """
        diag = sys_.ab[-1]
        if not (np.all(np.isfinite(diag)) and np.all(diag > 0)):
            raise PlanningError("degenerate cost: check for coincident gates or extreme durations")
        lo, hi = self._variable_bounds(lay, sys_, True)
        guess = self._solve_active_set(lay, sys_, lo, hi)
        if guess is not None:
            return guess
        for eps in (OSQP_EPS, OSQP_EPS_FALLBACK):
            if lay.bounded.size <= SCHUR_MAX_BOUNDED:
                z, iters, active = self._solve_schur(lay, sys_, lo, hi, eps)
            else:
                z, iters, active = self._solve_sparse(lay, sys_, lo, hi, eps)
            # Polish: the active set OSQP found, solved exactly (banded) and verified by the
            # KKT conditions; if the check fails, try once more at a tighter tolerance.
            self._remember_active(lay, z, active, lo, hi)
            exact = self._solve_active_set(lay, sys_, lo, hi)
            if exact is not None:
                return exact[0], max(iters, 1), exact[2]
        return self._feasible_polish(lay, sys_, z, active, lo, hi, max(iters, 1))

    def _feasible_polish(self, lay: Layout, sys_: QPSystem, z: FloatArray, active: np.ndarray,
                         lo: FloatArray, hi: FloatArray, iters: int
                         ) -> tuple[FloatArray, int, np.ndarray]:
        """When no active set passes the KKT check, OSQP's answer may overshoot a bound by
        about its tolerance: hold the bounds it found active, plus every one it oversteps, and
        solve the rest exactly, until nothing oversteps (a few rounds). The result meets every
        bound to 1e-9 and is optimal to OSQP's tolerance."""
        for _ in range(1 + lay.bounded.size):
            self._remember_active(lay, z, active, lo, hi)
            fixed = self._solve_fixed(lay, sys_, lo, hi)
            if fixed is None:
                break
            z, active = fixed
            zb = z[lay.bounded]
            tol = 1e-9 * (1.0 + np.abs(zb))
            over = (zb < lo - tol) | (zb > hi + tol)
            if not over.any():
                return z, iters, active
            active = np.union1d(active, lay.bounded[over])
        return z, iters, active

    def _solve_fixed(self, lay: Layout, sys_: QPSystem, lo: FloatArray, hi: FloatArray
                     ) -> tuple[FloatArray, np.ndarray] | None:
        """The remembered active bounds held at their bounds, the rest solved directly
        (banded): the variables and the active ones, or None if that system is singular."""
        if lay.warm.last_active is None:
            return None
        pos, upper = lay.warm.last_active  # positions in ``bounded`` and which side
        z_fix = np.where(upper, hi[pos], lo[pos])
        if not np.all(np.isfinite(z_fix)):
            return None
        active = lay.bounded[pos]
        fixed = np.zeros(lay.nv, dtype=bool)
        fixed[active] = True
        full = np.zeros(lay.nv)
        full[active] = z_fix
        rhs = -(sys_.q + band_matvec(lay, sys_.ab, full))  # fixed values moved to the right
        rhs[active] = z_fix
        _, z, info = scipy.linalg.lapack.dpbsv(fix_in_band(lay, sys_.ab, fixed), rhs, lower=0)
        if info != 0:
            return None
        return z, active

    def _solve_active_set(self, lay: Layout, sys_: QPSystem, lo: FloatArray, hi: FloatArray
                          ) -> tuple[FloatArray, int, np.ndarray] | None:
        """Warm start for a re-solve: the previous solve's active bounds held at their bounds,
        the rest solved directly (banded). Returned only if it satisfies the KKT conditions
        (free bounded variables inside their bounds, every active bound's multiplier of the
        right sign), which makes it the exact optimum of this convex QP; otherwise None."""
        solved = self._solve_fixed(lay, sys_, lo, hi)
        if solved is None:
            return None
        z, active = solved
        upper = lay.warm.last_active[1] if lay.warm.last_active is not None else np.zeros(0, bool)
        zb = z[lay.bounded]
        tol = 1e-9 * (1.0 + np.abs(zb))
        if np.any(zb < lo - tol) or np.any(zb > hi + tol):
            return None
        g = (band_matvec(lay, sys_.ab, z) + sys_.q)[active]  # half the cost's gradient
        gtol = 1e-9 * (1.0 + float(np.abs(sys_.q).max()))
        if np.any(np.where(upper, g > gtol, g < -gtol)):
            return None  # a bound the optimum would leave
        return z, 0, active

    def _remember_active(self, lay: Layout, z: FloatArray, active: np.ndarray,
                         lo: FloatArray, hi: FloatArray) -> None:
        pos = np.searchsorted(lay.bounded_sorted, active)
        pos = lay.bounded_order[pos]
        zb = z[lay.bounded[pos]]
        lay.warm.last_active = (pos, np.abs(zb - hi[pos]) < np.abs(zb - lo[pos]))

    def _solve_sparse(self, lay: Layout, sys_: QPSystem, lo: FloatArray, hi: FloatArray,
                      eps: float) -> tuple[FloatArray, int, np.ndarray]:
        d = 1.0 / np.sqrt(sys_.ab[-1])
        maps = lay.sparse_maps
        px = sys_.ab.ravel()[maps.band_pos] * d[maps.rows] * d[maps.band_pos % lay.nv]
        db = d[lay.bounded]
        x, y, iters = lay.warm.sparse.solve(maps.pattern, px, sys_.q * d, maps.A, lo / db,
                                            hi / db, eps)
        ymax = float(np.abs(y).max(initial=0.0))
        return x * d, iters, lay.bounded[np.abs(y) > 1e-6 * max(1.0, ymax)]

    def _solve_schur(self, lay: Layout, sys_: QPSystem, lo: FloatArray, hi: FloatArray,
                     eps: float) -> tuple[FloatArray, int, np.ndarray]:
        maps = lay.schur_maps
        flat = np.append(sys_.ab.ravel(), 0.0)
        b, f = lay.bounded, maps.free
        p_bb = flat[maps.bb]
        p_fb = flat[maps.fb]
        rhs = np.column_stack([p_fb, sys_.q[f]])
        if f.size:
            _, X, info = scipy.linalg.lapack.dpbsv(flat[maps.ff], rhs, lower=0)
            if info != 0:
                raise PlanningError("the cost matrix is not positive definite")
        else:
            X = rhs
        S = p_bb - p_fb.T @ X[:, :-1]
        q_s = sys_.q[b] - p_fb.T @ X[:, -1]
        ds = 1.0 / np.sqrt(np.diag(S))
        if not np.all(np.isfinite(ds)):
            raise PlanningError("degenerate cost: check for coincident gates or extreme durations")
        px = (S * ds[:, None] * ds[None, :])[maps.triu]
        xb, y, iters = lay.warm.schur.solve(maps.pattern, px, q_s * ds, maps.A, lo / ds,
                                            hi / ds, eps)
        zb = xb * ds
        z = np.empty(lay.nv)
        z[b] = zb
        z[f] = -(X[:, -1] + X[:, :-1] @ zb)
        ymax = float(np.abs(y).max(initial=0.0))
        return z, iters, b[np.abs(y) > 1e-6 * max(1.0, ymax)]

    def _finish(self, track: Track, lay: Layout, sys_: QPSystem, z: FloatArray, method: str,
                iters: int, active: np.ndarray, yaw: bool,
                pieces: tuple[int, ...] | None = None) -> Solution:
        T = sys_.T
        zz = np.append(z, 0.0)[lay.z_index]  # (S, nh, 3) slot values, constants as 0
        h = np.matmul(sys_.M, zz[..., None])[..., 0] + sys_.e  # (S, nh, 3)
        hhat = h * (T[:, None] ** self._expo)[:, :, None]
        scale = T ** (1.0 - 2 * self.options.minimize)
        cost = float(np.sum(scale * np.sum(hhat * np.matmul(self._h_cost, hhat), axis=(1, 2))))
        coef_tau = np.matmul(hermite_to_power(self.options.degree), hhat)  # (S, n, 3)
        powers = T[:, None] ** np.arange(self.options.degree + 1)
        coef = np.swapaxes(coef_tau, 1, 2) / powers[:, None, :]
        yaw_coef = NO_YAW
        if yaw and self.options.yaw == "forward":
            yaw0 = track.start.yaw_rad if track.start is not None else None
            yaw_coef = forward_yaw_coefficients(coef_tau, T, yaw0)
        off = int(track.start is not None)
        starts = np.concatenate(([0.0], np.cumsum(T)))
        if pieces is None:
            gate_times = starts[off:off + len(track.passages)]
        else:
            firsts = np.concatenate(([0], np.cumsum(pieces)))  # each segment's first piece
            gate_times = starts[firsts][off:off + len(track.passages)]
        traj = Trajectory(T, coef, gate_times, yaw_coef, cost, pieces=pieces)
        return Solution(traj, cost, method, h, z, active, iters, sys_)


def _rows_on_pieces(rows: HalfSpaces, pieces: tuple[int, ...] | None) -> HalfSpaces:
    """``rows`` given on segments (tau over the whole segment) moved onto ``pieces``."""
    if pieces is None or not rows.size:
        return rows
    k = np.array(pieces)[rows.segment]
    first = np.concatenate(([0], np.cumsum(pieces)))[rows.segment]
    x = rows.tau * k
    i = np.minimum(np.floor(x).astype(int), k - 1)
    return HalfSpaces(first + i, x - i, rows.normal, rows.offset)


def check_durations(durations_s: FloatArray, n_segments: int) -> None:
    """Refuse durations of the wrong count or outside [MIN_DURATION_S, MAX_DURATION_S]."""
    if durations_s.shape != (n_segments,):
        raise InvalidOptionError(
            f"expected {n_segments} segment durations, got shape {durations_s.shape}")
    bad = np.flatnonzero(~((durations_s >= MIN_DURATION_S) & (durations_s <= MAX_DURATION_S)))
    if bad.size:
        i = int(bad[0])
        raise PlanningError(
            f"segment {i} would last {durations_s[i]:.4g} s; durations must be "
            f"{MIN_DURATION_S}-{MAX_DURATION_S} s (change the speed or move the gates)")
