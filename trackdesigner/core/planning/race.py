"""Race lines: lap-time-optimal polynomial trajectories through gates as sets (MINCO + L-BFGS).

Representation (Wang et al. 2022, "Geometrically constrained trajectory optimization for
multicopters", MINCO with s = 4): ``N`` pieces of degree 7 through junction points
``q_1 .. q_{N-1}`` from a head state (the start, at rest) to a tail state. For fixed points and
durations ``T`` the minimum-snap coefficients ``c`` (8N, 3) solve one banded linear system
``M(T) c = b(q, head, tail)``: per junction the position and the continuity of derivatives
0..6. So the optimiser's variables are only the points and the durations; gradients with
respect to them come from one adjoint solve ``M^T G = dJ/dc`` on the same LU factors
(LAPACK ``dgbtrf`` / ``dgbtrs``, bandwidth 11 + 3).

Every gate segment (start -> passage 1 -> ... -> last passage [-> hover]) is ``K`` pieces
(``RaceOptions.pieces``): the ``K - 1`` points inside a segment are free, a passage's point
lives in the gate as a set. A rectangle gate's point is ``c + hw sin(xi_1) e_y + hh sin(xi_2)
e_z`` (the opening shrunk by the drone's radius and margin on each side); a sphere waypoint's
``c + r 2 xi / (1 + |xi|^2)`` (inside its radius). ``passage="centre"`` pins the points to the
gate centres (the paper's exact mode; the crossing direction stays free but must go through the
gate the right way).

Objective (world z up, SI units)::

    J = T_lap + BRAKE_TIME_WEIGHT * T_brake + w_E int |snap|^2
        + mu * sum_pieces (T_i / kappa) sum_j omega_j phi(p, v, a, j)(tau_j)
        + mu * sum_gates h(crossing)

``T_lap`` is the time of the last passage, ``T_brake`` the optional braking to a hover.
``phi`` sums cubic penalties ``h(g) = max(g, 0)^3`` of normalised constraint excesses at
``kappa + 1`` trapezoid samples per piece: the specific thrust ``f = a + g e_z + drag(v)``
within ``[f_min, f_max]`` (collective, mass-normalised), the body rate perpendicular to the
thrust axis ``|f_dot - (z_b . f_dot) z_b| / |f|`` (Mellinger & Kumar 2011), the speed, the tilt
where the vehicle limits it, and the clearance of the drone sphere from the ground, the walls,
every gate frame and obstacle (the same bodies as :mod:`.clearance`; their gradients by central
differences, only where a sample is near a body). Limits are the vehicle's times
``limit_margin`` (95 %: the controller keeps authority), and within the vehicle's margins
(:mod:`.margins`, :class:`~.margins.RaceMargins`): the thrust ``headroom`` from both ends of
its range, ``|jerk| <= headroom / response lag``, the bodies and the ground kept
``clearance + tube(speed)`` away (the tube's velocity gradient analytic, capped so that the
narrowest opening still fits), and per rectangle gate its depth: the first junction after a
passage at least ``frame half-depth + tube(speed at the passage)`` past its plane, the last
junction before it that far before (the approach: a line that hooks into a gate from beside
it crosses the frame's slab at a slant the tracking error turns into a hit), ``v . x >= 0``
between those junctions and the passage, and nowhere a backward motion inside a gate's
opening box (the frame's slab widened by the clearance). The depth rule needs 2+ pieces per
segment: with one (the preview) the next junction is the next gate, and only the crossing
direction and the certificate apply. ``mu`` grows by 10 per round until the
samples are within the limits; each round is one L-BFGS-B run (SciPy), warm-started.

The result is a plain :class:`~.trajectory.Trajectory` (one polynomial per piece, ``pieces``
per segment): the caller certifies it with the same continuous-time check as every plan
(``pipeline.plan_race_line`` does, with a local re-timing touch-up where a penalty left a small
violation).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numba import njit
from scipy.linalg import lapack
from scipy.optimize import minimize

from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.planning.clearance import (
    NEAR_WALL_TOLERANCE,
    ClearanceConfig,
    arena_clearance,
    flight_volume,
    nearest_gate_to_walls,
    static_clearance,
)
from trackdesigner.core.planning.feasibility import Violation, check_feasibility
from trackdesigner.core.planning.margins import MarginReport, RaceMargins, race_margins
from trackdesigner.core.planning.trajectory import Trajectory, falling_factorials
from trackdesigner.core.track.model import Box, Pole, Track
from trackdesigner.core.vehicle.params import GRAVITY_MPS2, VehicleLimits

ITERATIONS = 6000  # L-BFGS iterations of a race line (the Split-S: about 10 s)
PREVIEW_ITERATIONS = 400  # of a one-piece preview
SPHERE_FRACTION = 2.0 / 3.0  # of a sphere waypoint's radius the line may use
RACE_PIECES = 3  # pieces per gate segment by default (2.6 % off CPC's Split-S lap, 10 s)
DEGREE = 7
NCOEF = DEGREE + 1
KL, KU = 11, 3  # M's lower and upper bandwidth (see _System)
BRAKE_TIME_WEIGHT = 0.1  # the braking after the last passage counts this much per second
ENERGY_WEIGHT = 1e-4  # w_E as a fraction of (initial time / initial snap energy)
MU_START, MU_GROWTH, MU_ROUNDS = 1e2, 10.0, 6
ROUND_SHARES = (8, 4, 3, 2, 2, 1)  # of the iterations, per penalty round (the first finds the line)
MIN_THRUST_MPS2 = 2.5  # planned at least (a quarter g): near zero the mixer has no torque left
CROSSING_COS = 0.2  # a gate is crossed with v . axis >= this * |v|
CROSSING_SPEED_MPS = 1.0  # ... and v . axis >= this (from the second penalty round on)
DIRECTION_RAMP_M = 0.05  # the no-turning-back rules fade out over this beyond depth and box
END_CLUSTER = (0.005, 0.015, 0.03, 0.05)  # extra samples near both ends of a piece
PRELUDE_CHECK_DT_S = 0.005  # the one-piece prelude is checked for bodies at this step
PRELUDE_EXCESS = 0.1  # a one-piece line this far beyond a limit is not a start
PRELUDE_SHARE = 8  # the one-piece prelude's share of the iterations: 1 / this
BODY_SPACING = 0.5  # samples along the path every this many clearances, near bodies
MAX_BODY_SAMPLES = 400  # per piece
TOUCH_UP_GROWTH = 1.0
TOUCH_UPS = 4  # rounds of dense samples where the check still finds a violation
TOUCH_UP_ITERATIONS = 400
TOUCH_UP_SPACING_S = 0.002
TOUCH_UP_PAD_S = 0.03
TOUCH_UP_WEIGHT = 0.05  # of its piece's duration a touch-up sample stands for (~20 regular)
LOG_T_MIN, LOG_T_MAX = math.log(1e-3), math.log(200.0)
FD_STEP_M = 1e-5
PENALTY_ORDERS = 5  # the vehicle's penalties see position .. snap (snap: the rotors')
_INV_SQRT3 = 1.0 / math.sqrt(3.0)
GEOMETRY_BUFFER = 0.5  # of the margin: planned beyond the clearance the check asks for

_FF = np.array([falling_factorials(DEGREE, o) for o in range(NCOEF)])  # (order, power)


@dataclass(frozen=True)
class RaceOptions:
    """Settings of the race-line optimisation.

    Attributes:
        pieces: Polynomial pieces per gate segment (``--pieces K``); 1 is the quick preview.
        limit_margin: Fraction of every vehicle limit planned to, in (0, 1].
        passage: ``"set"``: anywhere inside the opening (shrunk by the drone's radius and
            margin) or the sphere; ``"centre"``: the gate centres exactly.
        samples_per_piece: Penalty samples per piece (kappa; trapezoid rule on kappa + 1).
        sphere_fraction: A sphere waypoint is passed within this fraction of its radius (the
            rest is the controller's: a line along the sphere's edge misses it by any
            tracking error).
        max_iterations: L-BFGS iterations over all rounds (None: ``PREVIEW_ITERATIONS`` for
            one piece, ``ITERATIONS`` for more).
        tolerance: A sample counts as within a limit when its normalised excess is below this.
        thrust_headroom_mps2, max_jerk_mps3, tube0_m, tube_s: The margins
            (:class:`~.margins.RaceMargins`); None: derived from the vehicle
            (:func:`~.margins.race_margins`). ``tube0_m = tube_s = 0`` turns the tube off,
            ``thrust_headroom_mps2 = 0`` with ``max_jerk_mps3 = inf`` the thrust and jerk margins.
        gate_depth: Plan every gate's depth and no backward pass (needs 2+ pieces).
        tilt_headroom_rad: Kept below a declared tilt limit (None: ``TILT_HEADROOM_FRACTION``
            of it; 0: plan to the limit times ``limit_margin``), rad.
    """

    pieces: int = RACE_PIECES
    limit_margin: float = 0.95
    passage: Literal["set", "centre"] = "set"
    samples_per_piece: int = 16
    sphere_fraction: float = SPHERE_FRACTION
    max_iterations: int | None = None
    tolerance: float = 2e-3
    thrust_headroom_mps2: float | None = None
    max_jerk_mps3: float | None = None
    tube0_m: float | None = None
    tube_s: float | None = None
    gate_depth: bool = True
    tilt_headroom_rad: float | None = None

    def __post_init__(self) -> None:
        for name in ("thrust_headroom_mps2", "max_jerk_mps3", "tube0_m", "tube_s",
                     "tilt_headroom_rad"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)
                                  or math.isnan(v) or v < 0):
                raise InvalidOptionError(f"{name} must be a number >= 0 or None, got {v!r}")
        if self.max_jerk_mps3 == 0:
            raise InvalidOptionError("max_jerk_mps3 must be positive (inf: no bound)")
        if not isinstance(self.gate_depth, bool):
            raise InvalidOptionError(f"gate_depth must be true or false, got {self.gate_depth!r}")
        if isinstance(self.pieces, bool) or not isinstance(self.pieces, int) \
                or not 1 <= self.pieces <= 8:
            raise InvalidOptionError(f"pieces must be an integer 1-8, got {self.pieces!r}")
        m = self.limit_margin
        if isinstance(m, bool) or not isinstance(m, int | float) or not 0 < m <= 1:
            raise InvalidOptionError(f"limit_margin must be in (0, 1], got {m!r}")
        if self.passage not in ("set", "centre"):
            raise InvalidOptionError(f"passage must be 'set' or 'centre', got {self.passage!r}")
        if not 0.0 <= self.sphere_fraction <= 1.0:
            raise InvalidOptionError("sphere_fraction must be in [0, 1]")
        if not 4 <= self.samples_per_piece <= 64:
            raise InvalidOptionError("samples_per_piece must be 4-64")
        if self.max_iterations is None:
            object.__setattr__(self, "max_iterations",
                               PREVIEW_ITERATIONS if self.pieces == 1 else ITERATIONS)
        elif not 1 <= self.max_iterations <= 1_000_000:
            raise InvalidOptionError("max_iterations must be 1-1000000")

    def margins(self, limits: VehicleLimits, track: Track | None = None,
                clearance: ClearanceConfig | None = None) -> RaceMargins:
        """The margins these options give for ``limits`` (None fields derived)."""
        return race_margins(limits, track, clearance,
                            thrust_headroom_mps2=self.thrust_headroom_mps2,
                            max_jerk_mps3=self.max_jerk_mps3, tube0_m=self.tube0_m,
                            tube_s=self.tube_s, gate_depth=self.gate_depth,
                            tilt_headroom_rad=self.tilt_headroom_rad)

    @property
    def budget(self) -> int:
        """The iteration budget (``max_iterations`` resolved)."""
        assert self.max_iterations is not None
        return self.max_iterations


@dataclass(frozen=True, eq=False)
class RaceLine:
    """What the optimisation returned.

    Attributes:
        trajectory: The race line (``pieces`` per segment), yaw not yet set (zero).
        lap_time_s: Time of the last passage, s.
        iterations: L-BFGS iterations over all rounds; ``evaluations``: objective evaluations.
        rounds: Penalty rounds run; ``max_excess``: the largest normalised limit excess left
            at the samples (<= ``tolerance``: within the planned limits there).
        cancelled: The progress callback asked to stop (the best line so far is returned).
        touch_ups: Rounds in which the continuous-time check still found a violation and
            dense samples were added there.
        rotor_peak_fraction: The most loaded rotor's largest thrust over its maximum, and
            ``rotor_floor_fraction`` the least loaded rotor's smallest thrust over the same
            maximum, along the line (:func:`rotor_loads`; NaN without a mixer).
        margins: The margins planned with; ``certificate``: the final line measured against
            them (:func:`~.margins.certify_margins`; set by the pipeline).
    """

    trajectory: Trajectory
    lap_time_s: float
    iterations: int
    evaluations: int
    rounds: int
    max_excess: float
    cancelled: bool
    touch_ups: int = 0
    rotor_peak_fraction: float = math.nan
    rotor_floor_fraction: float = math.nan
    margins: RaceMargins | None = None
    certificate: MarginReport | None = None


ROTOR_CHECK_DT_S = 0.002  # the rotor loads of a line are read at this step


def rotor_loads(trajectory: Trajectory, limits: VehicleLimits,
                dt_s: float = ROTOR_CHECK_DT_S) -> tuple[float, float]:
    """The most loaded rotor's peak and the least loaded one's floor along ``trajectory``, as
    fractions of a rotor's largest thrust (a rotor is within its range when both lie in
    [min/max, 1]): ``(|f| +- lever |alpha|) / max_thrust_mps2`` (collective-equivalent, see
    :attr:`VehicleLimits.mixer_lever_m`; at the worst yaw). NaN, NaN without a mixer."""
    if limits.mixer_lever_m <= 0.0:
        return math.nan, math.nan
    n = max(2, math.ceil(trajectory.duration_s / dt_s) + 1)
    X = trajectory.evaluate_up_to(np.linspace(0.0, trajectory.duration_s, n), 4)
    top, floor = -math.inf, math.inf
    kq, kl, lever = limits.quadratic_drag_per_m, limits.linear_drag_per_s, limits.mixer_lever_m
    for i in range(n):
        f, al = _rotor_load(X[1, i], X[2, i], X[3, i], X[4, i], kq, kl)
        top = max(top, f + lever * al)
        floor = min(floor, f - lever * al)
    return top / limits.max_thrust_mps2, floor / limits.max_thrust_mps2


Progress = Callable[[float, str], bool | None]
"""``progress(fraction, message)``; returning False asks the optimisation to stop."""


# ---------------------------------------------------------------------------------------------
# The MINCO system M(T) c = b.


class _System:
    """The banded minimum-snap system for N pieces (rows: 4 head, 8 per junction, 4 tail)."""

    def __init__(self, n_pieces: int) -> None:
        self.N = N = n_pieces
        self.n = n = NCOEF * N
        # Band storage for dgbtrf: ab[KL + KU + i - j, j] = M[i, j].
        self.ab = np.zeros((2 * KL + KU + 1, n))
        # Entries: constants (row, col, value) and T-dependent ones (row, col, derivative
        # order k, power l, piece): ff[k, l] T_piece^(l - k).
        self._const: list[tuple[int, int, float]] = []
        self._var: list[tuple[int, int, int, int, int]] = []  # (row, col, order, power, piece)
        for k in range(4):
            self._const.append((k, k, float(math.factorial(k))))
        for j in range(N - 1):
            r0 = 4 + 8 * j
            for lpow in range(NCOEF):
                self._var.append((r0, 8 * j + lpow, 0, lpow, j))
            for k in range(7):
                r = r0 + 1 + k
                for lpow in range(k, NCOEF):
                    self._var.append((r, 8 * j + lpow, k, lpow, j))
                self._const.append((r, 8 * (j + 1) + k, -float(math.factorial(k))))
        for k in range(4):
            r = n - 4 + k
            for lpow in range(k, NCOEF):
                self._var.append((r, 8 * (N - 1) + lpow, k, lpow, N - 1))
        const = np.array(self._const)
        self._c_rows = const[:, 0].astype(int)
        self._c_cols = const[:, 1].astype(int)
        self._c_vals = const[:, 2]
        var = np.array(self._var, dtype=int)
        self._v_rows, self._v_cols = var[:, 0], var[:, 1]
        self._v_order, self._v_pow, self._v_piece = var[:, 2], var[:, 3], var[:, 4]
        self._v_ff = _FF[self._v_order, self._v_pow]
        self._v_exp = self._v_pow - self._v_order
        self._band_rows_c = KL + KU + self._c_rows - self._c_cols
        self._band_rows_v = KL + KU + self._v_rows - self._v_cols
        # Rows whose entries depend on T_i: the end-of-piece evaluations (order k of piece i).
        end_rows = []  # (row, order, piece)
        for j in range(N - 1):
            r0 = 4 + 8 * j
            end_rows.append((r0, 0, j))
            for k in range(7):
                end_rows.append((r0 + 1 + k, k, j))
        for k in range(4):
            end_rows.append((n - 4 + k, k, N - 1))
        er = np.array(end_rows, dtype=int)
        self.end_row, self.end_order, self.end_piece = er[:, 0], er[:, 1], er[:, 2]
        self._lu: FloatArray | None = None
        self._piv: np.ndarray | None = None

    def factor(self, T: FloatArray) -> None:
        """LU-factor M(T) (T: piece durations, shape (N,))."""
        ab = self.ab
        ab[:] = 0.0
        ab[self._band_rows_c, self._c_cols] = self._c_vals
        ab[self._band_rows_v, self._v_cols] = self._v_ff * T[self._v_piece] ** self._v_exp
        lu, piv, info = lapack.dgbtrf(ab, KL, KU)
        if info != 0:
            raise np.linalg.LinAlgError(f"the MINCO system is singular (dgbtrf info {info})")
        self._lu, self._piv = lu, piv

    def solve(self, b: FloatArray, trans: int = 0) -> FloatArray:
        """``M^-1 b`` (or ``M^-T b``) for b (n, 3) with the last factors."""
        assert self._lu is not None and self._piv is not None
        x, info = lapack.dgbtrs(self._lu, KL, KU, b, self._piv, trans=trans)
        if info != 0:
            raise np.linalg.LinAlgError(f"dgbtrs info {info}")
        return x


# ---------------------------------------------------------------------------------------------
# The course: what is variable and how it maps to points.


@dataclass(frozen=True)
class _Passage:
    centre: FloatArray  # (3,)
    axes: FloatArray  # (d, 3): scaled directions of the set map (d = 0, 2 or 3)
    sphere: bool
    normal: FloatArray | None  # the gate's +x (None for a sphere)


class _Course:
    """The track as junctions, passages, pieces and the variable layout."""

    def __init__(self, track: Track, clearance: ClearanceConfig, options: RaceOptions,
                 hover_point: FloatArray | None,
                 pieces: tuple[int, ...] | None = None) -> None:
        assert track.start is not None
        self.track = track
        self.p0 = np.array(track.start.position, dtype=float)
        req = clearance.required_m
        passages = []
        for gi in track.passages:
            g = track.gates[gi]
            c = np.array(g.position, dtype=float)
            if options.passage == "centre":
                axes = np.zeros((0, 3))
            elif g.is_sphere:  # inside part of the radius: room for the tracking error
                axes = options.sphere_fraction * float(g.radius_m or 0.0) * np.eye(3)
            else:
                R = np.array(g.rotation)
                hw = max(0.0, 0.5 * g.width_m - req)
                hh = max(0.0, 0.5 * g.height_m - req)
                axes = np.array([hw * R[:, 1], hh * R[:, 2]])
            passages.append(_Passage(c, axes, g.is_sphere,
                                     None if g.is_sphere else np.array(g.rotation)[:, 0]))
        self.passages = passages
        self.P = len(passages)
        self.hover = hover_point is not None
        self.S = self.P + (1 if self.hover else 0)
        # Pieces per segment: the option's, or more where given (a repaired initial plan's).
        self.pieces = tuple(pieces) if pieces is not None else (options.pieces,) * self.S
        if len(self.pieces) != self.S or min(self.pieces) < 1:
            raise InvalidOptionError(f"pieces {self.pieces} do not match {self.S} segments")
        self.N = sum(self.pieces)
        ends = np.cumsum(self.pieces)  # piece index + 1 of every segment's last piece
        self.segment_end_piece = ends - 1
        self.hover_point = hover_point
        # Junction j (between pieces j and j+1): passage p where j + 1 == ends[p].
        self.junction_passage = np.full(self.N - 1, -1)
        for p_idx in range(min(self.P, self.S - 1) if not self.hover else self.P):
            if ends[p_idx] - 1 < self.N - 1:
                self.junction_passage[ends[p_idx] - 1] = p_idx
        self.free_junctions = np.flatnonzero(self.junction_passage < 0)
        # The tail: a hover rest point (free, at rest) or the last passage with free v, a, j.
        dims = [p.axes.shape[0] for p in passages]
        self.xi_offsets = np.concatenate(([0], np.cumsum(dims))).astype(int)
        self.xi_rows = np.repeat(np.arange(self.P), dims).astype(int)
        self.xi_cols = np.concatenate([np.arange(d) for d in dims]).astype(int) \
            if dims else np.zeros(0, int)
        self.centres = np.array([p.centre for p in passages]).reshape(-1, 3)
        self.sphere_idx = np.array([i for i, p in enumerate(passages)
                                    if p.sphere and p.axes.shape[0] == 3], dtype=int)
        self.radii = np.array([p.axes[0, 0] if p.sphere and p.axes.shape[0] == 3 else 0.0
                               for p in passages])
        self.rect_idx = np.array([i for i, p in enumerate(passages)
                                  if not p.sphere and p.axes.shape[0] == 2], dtype=int)
        self.rect_axes = np.array([passages[i].axes for i in self.rect_idx]).reshape(-1, 2, 3)
        o = self.N
        self.o_xi = o
        o += int(self.xi_offsets[-1])
        self.o_free = o
        o += 3 * self.free_junctions.size
        self.o_tail = o
        o += 3 if self.hover else 9
        self.size = o
        self.lap_pieces = int(ends[self.P - 1])  # pieces up to the last passage
        self.first_pieces = self.pieces[0]  # the first segment (the take-off rules)

    def passage_points(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Points (P, 3) and per passage the Jacobian dq/dxi, (P, 3, 3) (columns beyond the
        passage's dimension are zero)."""
        pts = self.centres.copy()
        jac = np.zeros((self.P, 3, 3))
        xi = np.zeros((self.P, 3))
        xi[self.xi_rows, self.xi_cols] = x[self.o_xi:self.o_free]
        sp = self.sphere_idx
        if sp.size:
            u = xi[sp]
            s2 = np.sum(u * u, axis=1)
            r = self.radii[sp]
            pts[sp] += (r * 2.0 / (1.0 + s2))[:, None] * u
            jac[sp] = (r[:, None, None] * (2.0 / (1.0 + s2))[:, None, None] * np.eye(3)
                       - (4.0 * r / (1.0 + s2) ** 2)[:, None, None]
                       * u[:, :, None] * u[:, None, :])
        rc = self.rect_idx
        if rc.size:
            ax = self.rect_axes  # (R, 2, 3)
            ang = xi[rc, :2]
            pts[rc] += np.einsum("rk,rka->ra", np.sin(ang), ax)
            jac[rc, :, :2] = (ax * np.cos(ang)[:, :, None]).transpose(0, 2, 1)
        return pts, jac

    def initial_xi(self, points: FloatArray) -> FloatArray:
        """Set parameters that put each passage at ``points`` (projected into its set)."""
        out = np.zeros(int(self.xi_offsets[-1]))
        for i, p in enumerate(self.passages):
            a, b = self.xi_offsets[i], self.xi_offsets[i + 1]
            if b == a:
                continue
            d = points[i] - p.centre
            if p.sphere:
                r = p.axes[0, 0]
                u = d / r if r > 0 else np.zeros(3)
                n = float(np.linalg.norm(u))
                if n > 0.95:
                    u *= 0.95 / n
                    n = 0.95
                # 2 xi / (1 + |xi|^2) = u: |xi| = (1 - sqrt(1 - n^2)) / n
                scale = (1.0 - math.sqrt(1.0 - n * n)) / (n * n) if n > 1e-12 else 0.5
                out[a:b] = u * scale
            else:
                for k in range(b - a):
                    ax = p.axes[k]
                    L2 = float(ax @ ax)
                    s = float(d @ ax) / L2 if L2 > 0 else 0.0
                    out[a + k] = math.asin(min(0.95, max(-0.95, s)))
        return out


# ---------------------------------------------------------------------------------------------
# Geometry: the same bodies as the clearance check, as a penalty with gradients.


class _Geometry:
    """Clearance excesses of sample points and their gradients (central differences)."""

    def __init__(self, track: Track, clearance: ClearanceConfig,
                 margins: RaceMargins | None = None) -> None:
        self.req = req = clearance.required_m
        m = margins or RaceMargins()
        self.tube0, self.tube_s, self.tube_cap = m.tube0_m, m.tube_s, m.max_tube_m
        self.tubed = (m.tube0_m > 0 or m.tube_s > 0) and m.max_tube_m > 0
        self.buffer = GEOMETRY_BUFFER * clearance.margin_m  # the cubic penalty's residual
        lower, upper = flight_volume(track)
        self.lower, self.upper = lower, upper
        near = nearest_gate_to_walls(track, lower, upper)
        # The walls as the check asks (a gate nearer to a wall than the clearance lowers it
        # to that gate's, less a tenth of the margin), planned beyond by the buffer; by half
        # that tenth next to such a gate (its centre may be the only way through).
        near_wall = near is not None and near < req
        self.wall_req = (near - NEAR_WALL_TOLERANCE * clearance.margin_m  # type: ignore[operator]
                         if near_wall else req)
        self.wall_buffer = (min(self.buffer, 0.5 * NEAR_WALL_TOLERANCE * clearance.margin_m)
                            if near_wall else self.buffer)
        start = track.start
        assert start is not None
        z0 = float(start.position[2])
        self.ground_req_first = min(req, z0)  # the take-off: only sinking below the start
        c0 = float(arena_clearance(np.array(start.position), lower, upper))
        self.wall_req_first = min(self.wall_req, c0)
        self.frame_half_depth = clearance.frame_depth_m / 2.0
        self.kernel_args = _kernel_bodies(track, self.frame_half_depth)

    def _bodies_min(self, p: FloatArray) -> FloatArray:
        """Smallest clearance (M,) of points (M, 3) from frames and obstacles (inf if none);
        the same distances as :mod:`.clearance` (compiled, with a bounding-sphere skip)."""
        return _bodies_min_kernel(np.ascontiguousarray(p), *self.kernel_args)

    @property
    def has_bodies(self) -> bool:
        """Any gate frame, pole or box."""
        return any(a.shape[0] for a in self.kernel_args[:3])

    def tube(self, v: FloatArray | None, m: int) -> tuple[FloatArray, FloatArray]:
        """The bodies' tube (M,) at velocities ``v`` (M, 3) and its gradient in v (M, 3):
        ``min(tube0 + tube_s |v|, cap)`` (zeros without a tube or velocities)."""
        if v is None or not self.tubed:
            return np.zeros(m), np.zeros((m, 3))
        sp = np.linalg.norm(v, axis=1)
        t = self.tube0 + self.tube_s * sp
        capped = t >= self.tube_cap
        dt = np.where(capped, 0.0, self.tube_s / np.maximum(sp, 1e-9))[:, None] * v
        return np.minimum(t, self.tube_cap), dt

    def excess(self, p: FloatArray, first: np.ndarray, ordered: bool = False,
               v: FloatArray | None = None
               ) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        """Penalty ``sum_k h(excess_k)`` per point (M,), its gradient in position and in
        velocity (M, 3) each and the largest normalised excess; ``first`` (M,) flags the
        samples under the take-off rules: bit 0 the ground's, bit 1 the walls' (only coming
        closer than the start counts); ``v`` (M, 3) the velocities (the tube grows the
        clearance from the ground and the bodies with speed; None: no tube)."""
        req = self.req
        tube, dtube = self.tube(v, p.shape[0])
        val, grad, gext, worst = _floor_and_walls(
            # (no buffer under a take-off rule: it asks for the start's own clearance)
            p, first, np.array([self.ground_req_first, req + self.buffer,
                                self.wall_req_first, self.wall_req + self.wall_buffer, req]),
            self.lower, self.upper, ordered, tube)
        gv = gext[:, None] * dtube
        if not self.has_bodies:
            return val, grad, gv, worst
        bv, bg, bgv, bworst = self.body_excess(p, v, (tube, dtube))
        return val + bv, grad + bg, gv + bgv, max(worst, bworst)

    def body_excess(self, p: FloatArray, v: FloatArray | None = None,
                    tube: tuple[FloatArray, FloatArray] | None = None
                    ) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        """The frames' and obstacles' part of :meth:`excess`: the nearest body's cubic
        penalty, its gradient in position (central differences) and in velocity (the tube),
        the largest normalised excess."""
        req = self.req
        val = np.zeros(p.shape[0])
        grad = np.zeros_like(p)
        t, dt = tube if tube is not None else self.tube(v, p.shape[0])
        gv = np.zeros_like(p)
        c = self._bodies_min(p)
        eb = (req + self.buffer + t - c) / req
        worst = float(eb.max()) if eb.size else -np.inf
        idx = np.flatnonzero(eb > 0)
        if idx.size:
            e_hit = eb[idx]
            val[idx] = e_hit**3
            q = p[idx]
            steps = np.concatenate([q + FD_STEP_M * d for d in np.eye(3)]
                                   + [q - FD_STEP_M * d for d in np.eye(3)])
            cs = self._bodies_min(steps).reshape(6, idx.size)
            dc = (cs[:3] - cs[3:]).T / (2.0 * FD_STEP_M)  # (m, 3)
            grad[idx] = (-3.0 * e_hit**2 / req)[:, None] * dc
            gv[idx] = (3.0 * e_hit**2 / req)[:, None] * dt[idx]
        return val, grad, gv, worst


def _kernel_bodies(track: Track, half_depth: float) -> tuple[FloatArray, ...]:
    """The track's frames, poles and boxes as flat arrays for :func:`_bodies_min_kernel`:
    frames (F, 16): centre, rotation (row-major, gate -> world), half opening (2), border,
    bounding radius; poles (P, 5): x, y, top, radius, bounding radius (about the axis centre);
    boxes (B, 8): centre, size, yaw, bounding radius."""
    fr = []
    for g in track.gates:
        if g.is_sphere:
            continue
        R = np.array(g.rotation)
        hw, hh = 0.5 * g.width_m, 0.5 * g.height_m
        bound = math.sqrt((hw + g.border_m) ** 2 + (hh + g.border_m) ** 2 + half_depth**2)
        fr.append([*g.position, *R.ravel(), hw, hh, g.border_m, bound])
    po = [[o.position[0], o.position[1], o.position[2], o.radius_m,
           math.hypot(o.radius_m, 0.5 * o.position[2])]
          for o in track.obstacles if isinstance(o, Pole)]
    bx = [[*o.center, *o.size, o.yaw_rad, 0.5 * math.sqrt(sum(x * x for x in o.size))]
          for o in track.obstacles if isinstance(o, Box)]
    return (np.array(fr, dtype=float).reshape(-1, 16), np.array(po, dtype=float).reshape(-1, 5),
            np.array(bx, dtype=float).reshape(-1, 8), np.array([half_depth]))


@njit(cache=True, nogil=True)
def _bodies_min_kernel(p: FloatArray, frames: FloatArray, poles: FloatArray, boxes: FloatArray,
                       half_depth: FloatArray) -> FloatArray:
    """Smallest clearance (M,) of points (M, 3) from the gate frames (Chebyshev distance to
    the bars, as :func:`.clearance.frame_clearance`), poles and boxes (Euclidean, as
    :func:`.clearance.pole_clearance` / :func:`.clearance.box_clearance`); a body whose
    bounding sphere is farther than the smallest clearance so far is skipped (a pole's or
    box's clearance is at least the distance to its bounding sphere, a frame's at least that
    over sqrt(3))."""
    m = p.shape[0]
    out = np.full(m, np.inf)
    hd = half_depth[0]
    for i in range(m):
        x, y, z = p[i, 0], p[i, 1], p[i, 2]
        best = np.inf
        for f in range(frames.shape[0]):
            dx, dy, dz = x - frames[f, 0], y - frames[f, 1], z - frames[f, 2]
            # the frame's clearance is a Chebyshev distance: at least the Euclidean distance
            # to the bounding sphere over sqrt(3)
            if (math.sqrt(dx * dx + dy * dy + dz * dz) - frames[f, 15]) * _INV_SQRT3 >= best:
                continue
            lx = frames[f, 3] * dx + frames[f, 6] * dy + frames[f, 9] * dz  # R^T d
            ly = frames[f, 4] * dx + frames[f, 7] * dy + frames[f, 10] * dz
            lz = frames[f, 5] * dx + frames[f, 8] * dy + frames[f, 11] * dz
            w, h, hb = frames[f, 12], frames[f, 13], 0.5 * frames[f, 14]
            ax, ay, az = abs(lx) - hd, abs(ly), abs(lz)
            tb = max(max(ax, ay - (w + 2.0 * hb)), abs(az - (h + hb)) - hb)
            sd = max(max(ax, abs(ay - (w + hb)) - hb), az - (h + 2.0 * hb))
            best = min(best, min(tb, sd))
        for k in range(poles.shape[0]):
            half = 0.5 * poles[k, 2]
            dx, dy, dz = x - poles[k, 0], y - poles[k, 1], z - half
            if math.sqrt(dx * dx + dy * dy + dz * dz) - poles[k, 4] >= best:
                continue
            q0 = math.sqrt(dx * dx + dy * dy) - poles[k, 3]
            q1 = abs(dz) - half
            c = math.sqrt(max(q0, 0.0) ** 2 + max(q1, 0.0) ** 2) + min(max(q0, q1), 0.0)
            best = min(best, c)
        for k in range(boxes.shape[0]):
            dx, dy, dz = x - boxes[k, 0], y - boxes[k, 1], z - boxes[k, 2]
            if math.sqrt(dx * dx + dy * dy + dz * dz) - boxes[k, 7] >= best:
                continue
            cy, sy = math.cos(boxes[k, 6]), math.sin(boxes[k, 6])
            q0 = abs(cy * dx + sy * dy) - 0.5 * boxes[k, 3]
            q1 = abs(-sy * dx + cy * dy) - 0.5 * boxes[k, 4]
            q2 = abs(dz) - 0.5 * boxes[k, 5]
            c = (math.sqrt(max(q0, 0.0) ** 2 + max(q1, 0.0) ** 2 + max(q2, 0.0) ** 2)
                 + min(max(q0, max(q1, q2)), 0.0))
            best = min(best, c)
        out[i] = best
    return out


@njit(cache=True, nogil=True)
def _floor_and_walls(p: FloatArray, first: np.ndarray, req: FloatArray, lower: FloatArray,
                     upper: FloatArray, ordered: bool, extra: FloatArray
                     ) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """Cubic penalties of points (M, 3) closer than required to the ground (z = 0) or a wall
    (x, y faces and the ceiling of ``lower``/``upper``), their gradient (M, 3) and the largest
    normalised excess. ``req``: ground (under its take-off rule, after), walls (under theirs,
    after), scale; ``first`` (M,) the take-off flags (bit 0 ground, bit 1 walls); ``extra``
    (M,) added to the ground's clearance outside its take-off rule (the tube), whose
    penalty's derivative in it comes back (M,) after the gradient.

    Under a take-off rule only coming closer than the start counts (the check's rule). With
    ``ordered`` (the samples in time order: the regular grid) the flagged samples may also
    not sink below any earlier one, up to the full clearance: once the path has climbed to it
    it stays there, as the check asks once the path first reaches it."""
    m = p.shape[0]
    val = np.zeros(m)
    grad = np.zeros((m, 3))
    gext = np.zeros(m)
    scale = req[4]
    worst = -np.inf
    high_z, high_w = req[0], req[2]  # the highest the take-off has reached (capped)
    for i in range(m):
        tubed = not first[i] & 1
        g_req = min(req[1], high_z) if first[i] & 1 else req[1] + extra[i]
        w_req = min(req[3], high_w) if first[i] & 2 else req[3]
        e = (g_req - p[i, 2]) / scale
        worst = max(worst, e)
        if e > 0.0:
            val[i] += e * e * e
            grad[i, 2] -= 3.0 * e * e / scale
            if tubed:
                gext[i] += 3.0 * e * e / scale
        nearest = np.inf
        for k in range(5):
            axis = 2 if k == 4 else k // 2
            if k == 4 or k % 2 == 1:
                c, sign = upper[axis] - p[i, axis], -1.0
            else:
                c, sign = p[i, axis] - lower[axis], 1.0
            nearest = min(nearest, c)
            e = (w_req - c) / scale
            worst = max(worst, e)
            if e > 0.0:
                val[i] += e * e * e
                grad[i, axis] -= sign * 3.0 * e * e / scale
        if ordered:
            if first[i] & 1:
                high_z = max(high_z, p[i, 2])
            if first[i] & 2:
                high_w = max(high_w, nearest)
    return val, grad, gext, worst


# ---------------------------------------------------------------------------------------------
# The objective.


class _Samples:
    """A set of extra samples sorted by piece: (piece, s, w), the basis rows of the orders
    they need (0..5 with every penalty, 0..2 for the bodies only), the runs of one piece."""

    def __init__(self, piece: np.ndarray, s: FloatArray, w: FloatArray,
                 flags: Callable[[np.ndarray, FloatArray], np.ndarray], full: bool) -> None:
        order = np.argsort(np.asarray(piece, dtype=int), kind="stable")
        self.piece = np.asarray(piece, dtype=int)[order]
        self.s = np.asarray(s, dtype=float)[order]
        self.w = np.asarray(w, dtype=float)[order]
        self.full = full
        self.runs = np.flatnonzero(np.diff(self.piece, prepend=-1) != 0)
        self.run_piece = self.piece[self.runs]
        self.first = flags(self.piece, self.s)
        self.B = _basis(self.s, PENALTY_ORDERS + 1 if full else 3)


def _smoothstep(u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``3u^2 - 2u^3`` of u clipped to [0, 1] and its derivative in u (0 outside)."""
    c = np.clip(u, 0.0, 1.0)
    return c * c * (3.0 - 2.0 * c), 6.0 * c * (1.0 - c)


def _basis(s: FloatArray, orders: int) -> FloatArray:
    """Derivatives 0..orders-1 of the power basis on normalised time ``s`` (M,):
    ``B[o, j, l] = ff[o, l] s_j^(l - o)``, shape (orders, M, 8)."""
    B = np.zeros((orders, s.size, NCOEF))
    for o in range(orders):
        for lpow in range(o, NCOEF):
            B[o, :, lpow] = _FF[o, lpow] * s ** (lpow - o)
    return B


def _end_rows(T: FloatArray, order: int) -> FloatArray:
    """Rows of the ``order``-th derivative at the end of pieces of durations ``T`` (R,):
    ``ff[order, l] T^(l - order)`` (zero below the order), shape (R, 8)."""
    e = np.arange(NCOEF) - order
    out: FloatArray = _FF[order] * np.where(e >= 0, T[:, None] ** np.maximum(e, 0), 0.0)
    return out


def _h(g: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Cubic penalty max(g, 0)^3 and its derivative."""
    gp = np.maximum(g, 0.0)
    return gp**3, 3.0 * gp**2


@njit(cache=True, nogil=True)
def _thrust_derivatives(v: FloatArray, a: FloatArray, jk: FloatArray, sn: FloatArray,
                        kq: float, kl: float, out: FloatArray) -> None:
    """The mass-normalised thrust f = a + g z + D(v) and its first two time derivatives into
    ``out`` (3, 3) rows, world frame, from v, a, j, snap (3,) with drag
    ``D = kq |v| v + kl v``."""
    sp = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    spc = max(sp, 1e-9)
    va = (v[0] * a[0] + v[1] * a[1] + v[2] * a[2]) / spc
    vj = (v[0] * jk[0] + v[1] * jk[1] + v[2] * jk[2]) / spc
    aa = a[0] * a[0] + a[1] * a[1] + a[2] * a[2]
    f, fd, fdd = out[0], out[1], out[2]
    for k in range(3):
        vh = v[k] / spc
        f[k] = a[k] + kq * sp * v[k] + kl * v[k]
        fd[k] = jk[k] + kq * (sp * a[k] + va * v[k]) + kl * a[k]
        # d2(|v| v)/dt2 = 2 (vh.a) a + |v| j + (vh.j) v + (|a|^2 - (vh.a)^2) vh
        fdd[k] = sn[k] + kq * (2.0 * va * a[k] + sp * jk[k] + vj * v[k]
                               + (aa - va * va) * vh) + kl * jk[k]
    f[2] += GRAVITY_MPS2


@njit(cache=True, nogil=True)
def _rotor_load(v: FloatArray, a: FloatArray, jk: FloatArray, sn: FloatArray, kq: float,
                kl: float) -> tuple[float, float]:
    """Collective thrust |f| (m/s^2) and the roll/pitch angular acceleration |alpha| (rad/s^2)
    of the flat outputs' derivatives v, a, j, snap (3,) each, world frame.

    The thrust axis z_b = f / |f| turns at z_b x f' / |f| and accelerates at
    alpha = f x (f'' - c f') / |f|^2 with c = 2 (f . f') / |f|^2 (the part perpendicular to
    z_b; the yaw torque is the yaw plan's and not counted here).
    """
    out = np.empty((3, 3))
    _thrust_derivatives(v, a, jk, sn, kq, kl, out)
    f, fd, fdd = out[0], out[1], out[2]
    n2 = max(f[0] * f[0] + f[1] * f[1] + f[2] * f[2], 1e-18)
    c = 2.0 * (f[0] * fd[0] + f[1] * fd[1] + f[2] * fd[2]) / n2
    u0, u1, u2 = fdd[0] - c * fd[0], fdd[1] - c * fd[1], fdd[2] - c * fd[2]
    w0 = f[1] * u2 - f[2] * u1
    w1 = f[2] * u0 - f[0] * u2
    w2 = f[0] * u1 - f[1] * u0
    return math.sqrt(n2), math.sqrt(w0 * w0 + w1 * w1 + w2 * w2) / n2


@njit(cache=True, nogil=True)
def _rotor_penalty(v: FloatArray, a: FloatArray, jk: FloatArray, sn: FloatArray,
                   consts: FloatArray, d: FloatArray, work: FloatArray
                   ) -> tuple[float, float]:
    """The rotors' cubic penalty at one sample and its largest normalised excess: the most
    and least loaded rotor within [bottom, top] thrust (collective-equivalent, see
    :attr:`VehicleLimits.mixer_lever_m`). Adds its gradient in v, a, j, snap to ``d`` (4, 3)
    where it is active: analytic in f, f', f'' and in j, snap; through the drag in v and a
    by central differences (only with drag). ``work``: scratch, (12, 3)."""
    kq, kl = consts[6], consts[7]
    lever, top, bottom = consts[9], consts[10], consts[11]
    _thrust_derivatives(v, a, jk, sn, kq, kl, work[0:3])
    f, fd, fdd = work[0], work[1], work[2]
    n2 = max(f[0] * f[0] + f[1] * f[1] + f[2] * f[2], 1e-18)
    n = math.sqrt(n2)
    ffd = f[0] * fd[0] + f[1] * fd[1] + f[2] * fd[2]
    c = 2.0 * ffd / n2
    u, w = work[3], work[4]
    for k in range(3):
        u[k] = fdd[k] - c * fd[k]
    w[0] = f[1] * u[2] - f[2] * u[1]
    w[1] = f[2] * u[0] - f[0] * u[2]
    w[2] = f[0] * u[1] - f[1] * u[0]
    wn = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    al = wn / n2
    hi = (n + lever * al - top) / top
    lo = (bottom - n + lever * al) / top
    worst = max(hi, lo)
    if worst <= 0.0:
        return 0.0, worst
    phi = 0.0
    dp_dn = 0.0
    dp_dal = 0.0
    if hi > 0.0:
        phi += hi * hi * hi
        dp_dn += 3.0 * hi * hi / top
        dp_dal += 3.0 * hi * hi * lever / top
    if lo > 0.0:
        phi += lo * lo * lo
        dp_dn -= 3.0 * lo * lo / top
        dp_dal += 3.0 * lo * lo * lever / top
    # |alpha| = |f x u| / |f|^2, u = f'' - c f', c = 2 (f . f') / |f|^2
    wh, gu = work[5], work[6]  # gu: d|alpha|/du = (wh x f) / n2
    for k in range(3):
        wh[k] = w[k] / wn if wn > 1e-12 else 0.0
    gu[0] = (wh[1] * f[2] - wh[2] * f[1]) / n2
    gu[1] = (wh[2] * f[0] - wh[0] * f[2]) / n2
    gu[2] = (wh[0] * f[1] - wh[1] * f[0]) / n2
    gufd = gu[0] * fd[0] + gu[1] * fd[1] + gu[2] * fd[2]
    G_f, G_fd, G_fdd = work[7], work[8], work[9]
    for k in range(3):
        # direct: d|f x u|/df = u x wh, and the 1 / n2; through c
        uxw = (u[(k + 1) % 3] * wh[(k + 2) % 3] - u[(k + 2) % 3] * wh[(k + 1) % 3])
        g_al_f = uxw / n2 - 2.0 * wn * f[k] / (n2 * n2) \
            - gufd * (2.0 * fd[k] / n2 - 4.0 * ffd * f[k] / (n2 * n2))
        g_al_fd = -c * gu[k] - gufd * 2.0 * f[k] / n2
        G_f[k] = dp_dn * f[k] / n + dp_dal * g_al_f
        G_fd[k] = dp_dal * g_al_fd
        G_fdd[k] = dp_dal * gu[k]
    if kq == 0.0 and kl == 0.0:
        for k in range(3):
            d[1, k] += G_f[k]
            d[2, k] += G_fd[k]
            d[3, k] += G_fdd[k]
        return phi, worst
    # snap and jerk analytic: f'' = s + kq (|v| j + (vh.j) v + ...) + kl j
    sp = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    spc = max(sp, 1e-9)
    vG = v[0] * G_fdd[0] + v[1] * G_fdd[1] + v[2] * G_fdd[2]
    for k in range(3):
        d[3, k] += G_fdd[k]
        d[2, k] += G_fd[k] + kq * (sp * G_fdd[k] + v[k] / spc * vG) + kl * G_fdd[k]
    # v and a: the gradient of G . (f, f', f'')(v, a) with j, snap held
    xv, xa = work[10], work[11]
    for k in range(3):
        xv[k] = v[k]
        xa[k] = a[k]
    out = np.empty((3, 3))
    vals = np.empty(2)
    for o in range(2):
        for k in range(3):
            x = xv if o == 0 else xa
            keep = x[k]
            h = 1e-6 * (1.0 + abs(keep))
            for side in range(2):
                x[k] = keep + h if side == 0 else keep - h
                _thrust_derivatives(xv, xa, jk, sn, kq, kl, out)
                f1, fd1, fdd1 = out[0], out[1], out[2]
                vals[side] = (G_f[0] * f1[0] + G_f[1] * f1[1] + G_f[2] * f1[2]
                              + G_fd[0] * fd1[0] + G_fd[1] * fd1[1] + G_fd[2] * fd1[2]
                              + G_fdd[0] * fdd1[0] + G_fdd[1] * fdd1[1]
                              + G_fdd[2] * fdd1[2])
            x[k] = keep
            d[o, k] += (vals[0] - vals[1]) / (2.0 * h)
    return phi, worst


@njit(cache=True, nogil=True)
def _norm_cap(x: FloatArray, max2: float, i: int, order: int, phi: FloatArray,
              d: FloatArray) -> float:
    """``h(g)`` of ``g = (|x|^2 - max^2) / max^2`` (x (3,) the sample's derivative of
    ``order``) added to ``phi[i]`` and its gradient to ``d[order, i]``; returns g."""
    x2 = x[0] * x[0] + x[1] * x[1] + x[2] * x[2]
    g = (x2 - max2) / max2
    if g > 0.0:
        phi[i] += g * g * g
        c = 3.0 * g * g * 2.0 / max2
        for k in range(3):
            d[order, i, k] += c * x[k]
    return g


@njit(cache=True, nogil=True)
def _vehicle_penalty(X: FloatArray, consts: FloatArray) -> tuple[FloatArray, FloatArray, float]:
    """Sum of the vehicle's cubic penalties per sample and their gradient.

    X: (5, M, 3) position, velocity, acceleration, jerk, snap per sample (world, SI);
    consts: v_max, f_max, f_min, w_max, tilted (0/1), cos(max tilt), quadratic and linear
    drag per mass, the thrust's largest rate, the mixer's lever (0: none) and the rotors'
    top and bottom (collective-equivalent), the largest |jerk|. Returns phi (M,),
    dphi/dX (5, M, 3) and the largest normalised excess. The rotors' term (snap enters
    there) is differentiated by central differences where it is active (rarely: near the flips).
    """
    v_max, f_max, f_min, w_max = consts[0], consts[1], consts[2], consts[3]
    tilted, cos_tilt, kq, kl = consts[4] > 0.5, consts[5], consts[6], consts[7]
    fr2 = consts[8] * consts[8]
    m = X.shape[1]
    phi = np.zeros(m)
    d = np.zeros((5, m, 3))
    rotors = consts[9] > 0.0
    work = np.empty((12, 3))
    worst = -np.inf
    vm2, fm2, wm2 = v_max * v_max, f_max * f_max, w_max * w_max
    fl2 = f_min * f_min
    jm2 = consts[12] * consts[12]
    f = np.empty(3)
    fd = np.empty(3)
    vh = np.empty(3)
    gf = np.empty(3)
    gfd = np.empty(3)
    for i in range(m):
        v = X[1, i]
        a = X[2, i]
        jk = X[3, i]
        v2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
        worst = max(worst, _norm_cap(v, vm2, i, 1, phi, d))
        sp = math.sqrt(v2)
        spc = max(sp, 1e-9)
        va = 0.0
        for k in range(3):
            vh[k] = v[k] / spc
            va += vh[k] * a[k]
        for k in range(3):
            f[k] = a[k] + kq * sp * v[k] + kl * v[k]
            fd[k] = jk[k] + kq * (sp * a[k] + v[k] * va) + kl * a[k]
        f[2] += GRAVITY_MPS2
        f2 = f[0] * f[0] + f[1] * f[1] + f[2] * f[2]
        for k in range(3):
            gf[k] = 0.0
            gfd[k] = 0.0
        g_hi = (f2 - fm2) / fm2
        g_lo = (fl2 - f2) / fl2  # on the floor's own scale (on the top's it barely bit)
        worst = max(worst, max(g_hi, g_lo))
        if g_hi > 0.0:
            phi[i] += g_hi * g_hi * g_hi
            c = 3.0 * g_hi * g_hi * 2.0 / fm2
            for k in range(3):
                gf[k] += c * f[k]
        if g_lo > 0.0:
            phi[i] += g_lo * g_lo * g_lo
            c = 3.0 * g_lo * g_lo * 2.0 / fl2
            for k in range(3):
                gf[k] -= c * f[k]
        # body rate^2 = (|fd|^2 |f|^2 - (f.fd)^2) / |f|^4
        f2c = max(f2, 1e-12)
        fdfd = fd[0] * fd[0] + fd[1] * fd[1] + fd[2] * fd[2]
        ffd = f[0] * fd[0] + f[1] * fd[1] + f[2] * fd[2]
        num = fdfd * f2 - ffd * ffd
        w2 = num / (f2c * f2c)
        g = (w2 - wm2) / wm2
        worst = max(worst, g)
        if g > 0.0:
            phi[i] += g * g * g
            c = 3.0 * g * g / wm2
            inv4 = 1.0 / (f2c * f2c)
            for k in range(3):
                gfd[k] += c * 2.0 * (fd[k] * f2 - ffd * f[k]) * inv4
                gf[k] += c * ((2.0 * fdfd * f[k] - 2.0 * ffd * fd[k]) * inv4
                              - 4.0 * num / (f2c * f2c * f2c) * f[k])
        # thrust rate (d|f|/dt)^2 = (f.fd)^2 / |f|^2 within the rotors' slew
        r2 = ffd * ffd / f2c
        g = (r2 - fr2) / fr2
        worst = max(worst, g)
        if g > 0.0:
            phi[i] += g * g * g
            c = 3.0 * g * g / fr2
            for k in range(3):
                gfd[k] += c * 2.0 * ffd * f[k] / f2c
                gf[k] += c * (2.0 * ffd * fd[k] / f2c - 2.0 * ffd * ffd * f[k] / (f2c * f2c))
        # |jerk| within what a loop lagging the commands follows (the margins' bound)
        worst = max(worst, _norm_cap(jk, jm2, i, 3, phi, d))
        if tilted:
            fn = max(math.sqrt(f2), 1e-9)
            cz = f[2] / fn
            g = cos_tilt - cz
            worst = max(worst, g)
            if g > 0.0:
                phi[i] += g * g * g
                c = 3.0 * g * g
                for k in range(3):
                    dcz = -f[k] * f[2] / (fn * fn * fn)
                    if k == 2:
                        dcz += 1.0 / fn
                    gf[k] -= c * dcz
        # chain: f(a, v), fd(j, a, v); J_D = kq (|v| I + |v| vh vh^T) + kl I (symmetric)
        for k in range(3):
            d[2, i, k] += gf[k]
            d[3, i, k] += gfd[k]
        if kq > 0.0 or kl > 0.0:
            vgf = vh[0] * gf[0] + vh[1] * gf[1] + vh[2] * gf[2]
            vgfd = vh[0] * gfd[0] + vh[1] * gfd[1] + vh[2] * gfd[2]
            ua = gfd[0] * a[0] + gfd[1] * a[1] + gfd[2] * a[2]
            for k in range(3):
                d[1, i, k] += kq * (sp * gf[k] + vh[k] * vgf * sp) + kl * gf[k]
                d[2, i, k] += kq * (sp * gfd[k] + vh[k] * vgfd * sp) + kl * gfd[k]
                # H^T u, H = kq (a vh^T + (vh.a) I + vh a^T - (vh.a) vh vh^T)
                d[1, i, k] += kq * (vh[k] * ua + va * gfd[k] + a[k] * vgfd
                                    - va * vh[k] * vgfd)
        if rotors:
            p_r, w_r = _rotor_penalty(v, a, jk, X[4, i], consts, d[1:, i], work)
            worst = max(worst, w_r)
            phi[i] += p_r
    return phi, d, worst


class _Objective:
    """J(x) and dJ/dx for the race line (see the module docstring)."""

    def __init__(self, course: _Course, limits: VehicleLimits, geometry: _Geometry,
                 options: RaceOptions, margins: RaceMargins | None = None) -> None:
        self.course = course
        self.sys = _System(course.N)
        margins = margins or RaceMargins(gate_depth=False)
        self.margins = margins
        m = options.limit_margin
        self.v_max = limits.max_speed_mps * m
        # the thrust within the margin and the loops' headroom at both ends (kept where the
        # headroom would leave less than a tenth of the range above hover)
        h = margins.thrust_headroom_mps2
        self.f_max = min(GRAVITY_MPS2 + (limits.max_thrust_mps2 - GRAVITY_MPS2) * m,
                         max(limits.max_thrust_mps2 - h,
                             GRAVITY_MPS2 + 0.1 * (limits.max_thrust_mps2 - GRAVITY_MPS2)))
        self.f_min = max(limits.min_thrust_mps2 / m, MIN_THRUST_MPS2,
                         min(limits.min_thrust_mps2 + h, 0.5 * GRAVITY_MPS2))
        self.w_max = limits.max_body_rate_rad_s * m
        self.tilted = limits.max_tilt_rad < math.pi - 1e-9
        self.cos_tilt = math.cos(margins.planned_tilt_rad(limits.max_tilt_rad, m))
        self.kq = limits.quadratic_drag_per_m
        self.kl = limits.linear_drag_per_s
        self.geometry = geometry
        self.fd_max = limits.max_thrust_rate_mps3 * m
        self.consts = np.array([self.v_max, self.f_max, self.f_min, self.w_max,
                                1.0 if self.tilted else 0.0, self.cos_tilt, self.kq, self.kl,
                                min(self.fd_max, 1e12), limits.mixer_lever_m, self.f_max,
                                # the least loaded rotor keeps the headroom too: at the
                                # floor the attitude loop has no torque to turn with
                                limits.min_thrust_mps2 + max((1.0 - m) * (
                                    limits.max_thrust_mps2 - limits.min_thrust_mps2), h),
                                min(margins.max_jerk_mps3, 1e12)])
        # Samples on normalised time: kappa + 1 uniform, plus a cluster at both ends (a gate's
        # frame is a few centimetres thick: near a passage the samples must be dense).
        kappa = options.samples_per_piece
        ends = np.array(END_CLUSTER)
        s = np.unique(np.concatenate([np.linspace(0.0, 1.0, kappa + 1), ends, 1.0 - ends]))
        self.s = s
        w = np.zeros(s.size)  # trapezoid weights on the grid, summing to 1
        w[1:] += 0.5 * np.diff(s)
        w[:-1] += 0.5 * np.diff(s)
        self.omega = w
        # Normalised-time basis per order: B[o][j, l] = ff[o, l] s_j^(l - o)
        self.B = _basis(s, PENALTY_ORDERS + 1)
        self.B_flat = self.B.reshape(-1, NCOEF)  # (6 * samples, 8)
        # (5, 8, samples): the penalties' orders 0..4
        self.BT_orders = np.ascontiguousarray(self.B[:PENALTY_ORDERS].transpose(0, 2, 1))
        # The first segment's samples (the take-off rules).
        self._grid_piece = np.repeat(np.arange(course.N), s.size)
        self._grid_s = np.tile(s, course.N)
        # The take-off rules hold until these times (s): the ground's until the path first
        # reaches the clearance, the walls' until it is first clear of them (set per round).
        self.takeoff_until_s = (0.0, 0.0)
        self.durations_s = np.ones(course.N)
        self.first = self.takeoff_flags(self._grid_piece, self._grid_s)
        self.extra: list[_Samples] = []
        self.mu = MU_START
        rect = [i for i, p in enumerate(course.passages) if p.normal is not None]
        self._cross_pieces = np.array([course.segment_end_piece[i] for i in rect], dtype=int)
        self._cross_normals = np.array([course.passages[i].normal for i in rect]).reshape(-1, 3)
        gates = [course.track.gates[course.track.passages[i]] for i in rect]
        self._slab_rot = np.array([g.rotation for g in gates]).reshape(-1, 3, 3)
        self._slab_centre = np.array([g.position for g in gates], dtype=float).reshape(-1, 3)
        req = geometry.req
        self._slab_half = np.array([[max(0.0, 0.5 * g.width_m - req) - geometry.buffer,
                                     max(0.0, 0.5 * g.height_m - req) - geometry.buffer]
                                    for g in gates]).reshape(-1, 2)
        self._slab_depth = geometry.frame_half_depth + req
        self._slab_scale = req
        self._setup_depths(course, geometry, margins)
        self.w_energy = 0.0
        self.evaluations = 0
        self.time_weight = np.ones(course.N)
        self.time_weight[course.lap_pieces:] = BRAKE_TIME_WEIGHT
        # Snap energy matrix on normalised time: Q[l, m] for l, m >= 4.
        q = np.zeros((NCOEF, NCOEF))
        for a in range(4, NCOEF):
            for b in range(4, NCOEF):
                q[a, b] = _FF[4, a] * _FF[4, b] / (a + b - 7)
        self.Qs = q

    def _setup_depths(self, course: _Course, geometry: _Geometry, margins: RaceMargins) -> None:
        """The gate-depth rule's pieces: per rectangle passage the piece ending there, the
        one after it (whose end, the first junction after the passage, must lie the depth
        past the plane; none with one piece per segment) and the one before it (whose end,
        the last junction before, that far before the plane); per piece up to two gate axes
        the velocity may not turn against (the pieces between those junctions and the
        passage); every rectangle gate's opening box for the no-backward rule."""
        N = course.N
        self._dir_normals = np.zeros((N, 2, 3))
        self._dir_centres = np.zeros((N, 2, 3))
        rows: list[tuple[int, int, int, int]] = []  # (passage, piece at it, after, before)
        if margins.gate_depth:
            for p, pas in enumerate(course.passages):
                if pas.normal is None:
                    continue
                i = int(course.segment_end_piece[p])
                after = i + 1 if p + 1 < course.S and course.pieces[p + 1] >= 2 else -1
                before = i - 1 if course.pieces[p] >= 2 else -1
                if after < 0 and before < 0:
                    continue
                rows.append((p, i, after, before))
                for k in ([after] if after >= 0 else []) + ([i] if before >= 0 else []):
                    slot = 0 if not self._dir_normals[k, 0].any() else 1
                    self._dir_normals[k, slot] = pas.normal
                    self._dir_centres[k, slot] = course.centres[p]
        self._depth_rows = np.array(rows, dtype=int).reshape(-1, 4)
        self._depth_normals = np.array([course.passages[r[0]].normal for r in rows]
                                       ).reshape(-1, 3)
        self._depth_centres = course.centres[self._depth_rows[:, 0]] if rows \
            else np.zeros((0, 3))
        self._depth_half = geometry.frame_half_depth
        gates = [g for g in course.track.gates if not g.is_sphere] if margins.gate_depth else []
        self._box_rot = np.array([g.rotation for g in gates]).reshape(-1, 3, 3)
        self._box_centre = np.array([g.position for g in gates], dtype=float).reshape(-1, 3)
        self._box_half = np.array([[geometry.frame_half_depth + geometry.req, 0.5 * g.width_m,
                                    0.5 * g.height_m] for g in gates]).reshape(-1, 3)

    def _directions(self, X: FloatArray) -> tuple[float, FloatArray, FloatArray, float]:
        """The no-turning-back rules at the regular samples X (orders >= 2, N, samples, 3):
        ``w(p) h(-v . n / CROSSING_SPEED_MPS)`` on the pieces next to a passage (its gate's
        axis n, w = 1 within the required depth of its plane) and, anywhere, inside a
        rectangle gate's opening box (the frame's slab widened by the clearance; w = 1 in
        it). Beyond the depth or the box w falls to 0 smoothly over DIRECTION_RAMP_M (a mask
        would be a wall the optimiser cannot see: on a perturbed lsy 2025/26 course a start
        through a box the wrong way stalled at a 52 s lap). Summed (times mu), its gradient in
        p and v (each N, samples, 3) and the largest excess where w = 1."""
        p, v = X[0], X[1]
        gv, gp_ = np.zeros_like(v), np.zeros_like(p)
        J, worst = 0.0, -np.inf
        scale, ramp = CROSSING_SPEED_MPS, DIRECTION_RAMP_M
        m = self.margins
        speed = np.linalg.norm(v, axis=2)  # (N, s)
        depth = self._depth_half + m.tube0_m + m.tube_s * speed
        for slot in range(2):
            n = self._dir_normals[:, slot]  # (N, 3)
            live: np.ndarray = np.asarray(n.any(axis=1))
            if not live.any():
                continue
            g = -np.einsum("nsa,na->ns", v, n) / scale
            off = np.einsum("nsa,na->ns", p - self._dir_centres[:, slot, None, :], n)
            dist = np.abs(off)
            # w: 1 while the sample is within the required depth of the gate's plane, then
            # to 0 over the ramp: past it the line may turn (the junction rule keeps it
            # that far out)
            w, dw = _smoothstep((depth + ramp - dist) / ramp)
            w[~live] = 0.0
            full = live[:, None] & (dist <= depth)
            if full.any():
                worst = max(worst, float(g[full].max()))
            gpos = np.maximum(g, 0.0)
            h = gpos**3
            J += float(np.sum(w * h))
            gv -= (w * 3.0 * gpos**2 / scale)[:, :, None] * n[:, None, :]
            dwd = np.where(live[:, None], dw / ramp, 0.0) * h  # dJ/d(depth - dist)
            gp_ -= (dwd * np.sign(off))[:, :, None] * n[:, None, :]
            if m.tube_s:
                gv += (dwd * m.tube_s / np.maximum(speed, 1e-9))[:, :, None] * v
        if self._box_rot.shape[0]:
            pf, vf = p.reshape(-1, 3), v.reshape(-1, 3)
            loc = np.einsum("gij,gmi->gmj", self._box_rot, pf[None] - self._box_centre[:, None])
            half = self._box_half[:, None, :]
            near = np.all(np.abs(loc) < half + ramp, axis=2)  # (G, M)
            if near.any():
                gi, mi = np.nonzero(near)
                lk = loc[gi, mi]  # (K, 3)
                sk, dsk = _smoothstep((half[gi, 0] + ramp - np.abs(lk)) / ramp)
                w = np.prod(sk, axis=1)
                nrm = self._box_rot[gi, :, 0]  # (K, 3)
                g = -np.einsum("ka,ka->k", vf[mi], nrm) / scale
                inside = np.all(np.abs(lk) <= half[gi, 0], axis=1)
                if inside.any():
                    worst = max(worst, float(g[inside].max()))
                gpos = np.maximum(g, 0.0)
                h = gpos**3
                J += float(np.sum(w * h))
                np.add.at(gv.reshape(-1, 3), mi, -(w * 3.0 * gpos**2 / scale)[:, None] * nrm)
                # dw/dloc_j = prod_{i != j} s_i * s_j' * d(u_j)/d(loc_j), u_j's slope -sign/ramp
                others = np.stack([sk[:, 1] * sk[:, 2], sk[:, 0] * sk[:, 2],
                                   sk[:, 0] * sk[:, 1]], axis=1)
                dloc = others * dsk * (-np.sign(lk) / ramp) * h[:, None]  # (K, 3)
                np.add.at(gp_.reshape(-1, 3), mi,
                          np.einsum("kij,kj->ki", self._box_rot[gi], dloc))
        return self.mu * J, self.mu * gp_, self.mu * gv, worst

    def _depths(self, T: FloatArray, coef: FloatArray, gc: FloatArray, gT: FloatArray
                ) -> tuple[float, float]:
        """The gate depths: the first junction after a passage at least
        ``half depth + tube(speed at the passage)`` past the gate's plane and the last one
        before it that far before (``h`` of the shortfall over the clearance); added into
        gc, gT in place; the value (times mu) and the largest excess."""
        rows = self._depth_rows
        if rows.shape[0] == 0:
            return 0.0, -np.inf
        m = self.margins
        scale = self._slab_scale
        n, c = self._depth_normals, self._depth_centres
        pc = rows[:, 1]
        Ti = T[pc]
        b1, b2 = _end_rows(Ti, 1), _end_rows(Ti, 2)
        v = np.einsum("rl,rla->ra", b1, coef[pc])
        acc = np.einsum("rl,rla->ra", b2, coef[pc])
        sp = np.maximum(np.linalg.norm(v, axis=1), 1e-9)
        D = self._depth_half + m.tube0_m + m.tube_s * sp
        J, worst = 0.0, -np.inf
        dv = np.zeros_like(v)
        for col, side in ((2, 1.0), (3, -1.0)):
            has = rows[:, col] >= 0
            if not has.any():
                continue
            k = np.where(has, rows[:, col], 0)
            Tk = T[k]
            e0, e1 = _end_rows(Tk, 0), _end_rows(Tk, 1)
            q = np.einsum("rl,rla->ra", e0, coef[k])
            qv = np.einsum("rl,rla->ra", e1, coef[k])
            g = (D - side * np.sum((q - c) * n, axis=1)) / scale
            g = np.where(has, g, -np.inf)
            worst = max(worst, float(g.max()))
            gp = np.maximum(g, 0.0)
            if not gp.any():
                continue
            J += self.mu * float(np.sum(gp**3))
            dJ = self.mu * 3.0 * gp**2 / scale  # dJ/dg / scale
            dq = -side * dJ[:, None] * n
            np.add.at(gc, k, e0[:, :, None] * dq[:, None, :])
            np.add.at(gT, k, np.sum(dq * qv, axis=1))
            dv += (dJ * m.tube_s / sp)[:, None] * v
        if dv.any():
            np.add.at(gc, pc, b1[:, :, None] * dv[:, None, :])
            np.add.at(gT, pc, np.sum(dv * acc, axis=1))
        return J, worst

    # -- unpack ------------------------------------------------------------------------------
    def unpack(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Durations (N,), b (8N, 3), passage Jacobians, passage points (P, 3)."""
        c = self.course
        T = np.exp(np.clip(x[:c.N], LOG_T_MIN, LOG_T_MAX))
        pts, jacs = c.passage_points(x)
        b = np.zeros((self.sys.n, 3))
        b[0] = c.p0
        jp = c.junction_passage
        rows = 4 + 8 * np.arange(c.N - 1)
        is_pass = jp >= 0
        b[rows[is_pass]] = pts[jp[is_pass]]
        free = x[c.o_free:c.o_tail].reshape(-1, 3)
        b[rows[c.free_junctions]] = free
        tail = x[c.o_tail:]
        n = self.sys.n
        if c.hover:
            b[n - 4] = tail
        else:
            b[n - 4] = pts[-1]
            b[n - 3:n] = tail.reshape(3, 3)
        return T, b, jacs, pts

    def coefficients(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Durations (N,) and coefficients (N, 8, 3) in local time (seconds)."""
        T, b, _, _ = self.unpack(x)
        self.sys.factor(T)
        c = self.sys.solve(b)
        return T, c.reshape(self.course.N, NCOEF, 3)

    # -- samples -----------------------------------------------------------------------------
    def samples(self, T: FloatArray, coef: FloatArray, orders: int = 5) -> FloatArray:
        """Derivatives 0..orders-1 at the samples: (orders, N, kappa+1, 3)."""
        scale = T[:, None] ** np.arange(NCOEF)  # c~ = c T^l (normalised time)
        ct = coef * scale[:, :, None]
        ns = self.s.size
        out = np.matmul(self.B_flat[:orders * ns], ct)  # (N, orders * samples, 3)
        out = out.reshape(ct.shape[0], orders, ns, 3).transpose(1, 0, 2, 3)
        inv = T[None, :] ** -np.arange(orders)[:, None]  # (orders, N)
        return out * inv[:, :, None, None]

    def _pointwise(self, X: FloatArray, first: np.ndarray, ordered: bool = False
                   ) -> tuple[FloatArray, FloatArray, float]:
        """Penalty phi per sample (...) and dphi/d(p, v, a, j, snap) (5, ..., 3); the largest
        normalised excess. X: derivatives 0..4 (or more) at the samples, (>= 5, ..., 3);
        ``first``: the samples in the first segment, flat."""
        shape = X.shape[1:-1]
        flat = np.ascontiguousarray(X[:PENALTY_ORDERS].reshape(PENALTY_ORDERS, -1, 3))
        phi, d, worst = _vehicle_penalty(flat, self.consts)
        gv, gg, gvel, gworst = self.geometry.excess(flat[0], first, ordered, flat[1])
        phi += gv
        d[0] += gg
        d[1] += gvel
        return phi.reshape(shape), d.reshape(PENALTY_ORDERS, *shape, 3), max(worst, gworst)

    # -- value and gradient ------------------------------------------------------------------
    def __call__(self, x: FloatArray) -> tuple[float, FloatArray]:
        self.evaluations += 1
        course, sysm = self.course, self.sys
        N = course.N
        T, b, jacs, _ = self.unpack(x)
        sysm.factor(T)
        cflat = sysm.solve(b)
        coef = cflat.reshape(N, NCOEF, 3)
        gc = np.zeros_like(coef)  # dJ/dc
        gT = np.zeros(N)  # dJ/dT (explicit)
        # time
        J = float(self.time_weight @ T)
        gT += self.time_weight
        # snap energy, its gradient in c and, with c fixed, in T: |snap(T_i)|^2
        E, dE_dc = self.snap_energy(T, coef)
        J += self.w_energy * E
        gc += self.w_energy * dE_dc
        snap_end = np.einsum("rl,rla->ra", _end_rows(T, 4), coef)
        gT += self.w_energy * np.einsum("na,na->n", snap_end, snap_end)
        # penalties at the samples
        X = self.samples(T, coef, PENALTY_ORDERS + 1)
        phi, dphi, worst = self._pointwise(X, self.first, ordered=True)
        mu, om = self.mu, self.omega
        wT = T[:, None] * om[None, :]  # (N, samples) quadrature weights
        J += mu * float(np.sum(wT * phi))
        gT += mu * (phi @ om)
        # d/dT through tau_j = s_j T: sum_o dphi_o . X_{o+1} s_j
        dot = np.einsum("onsa,onsa->ns", dphi, X[1:PENALTY_ORDERS + 1])
        gT += mu * np.sum(wT * dot * self.s[None, :], axis=1)
        # d/dc: sum_o (B_o^T (w dphi_o)) T^(l - o), all orders in one product
        wd = (wT[None, :, :, None] * dphi).transpose(1, 0, 2, 3)  # (N, 5, samples, 3)
        go = np.matmul(self.BT_orders, wd)  # (N, 5, 8, 3)
        tp = T[:, None, None] ** (np.arange(NCOEF)[None, None, :]
                                  - np.arange(PENALTY_ORDERS)[None, :, None])
        gc += mu * np.sum(go * tp[:, :, :, None], axis=1)
        # no turning back next to a passage, no backward pass through an opening
        Jd, gpd, gv, w_dir = self._directions(X)
        if Jd > 0.0:
            J += Jd
            gT += np.einsum("nsa,nsa->n", gv, X[2] * self.s[None, :, None])
            gT += np.einsum("nsa,nsa->n", gpd, X[1] * self.s[None, :, None])
            # tp[:, o] = T^(l - o): the same powers as the pointwise penalties'
            gc += np.einsum("sl,nsa->nla", self.B[1], gv) * tp[:, 1, :, None]
            gc += np.einsum("sl,nsa->nla", self.B[0], gpd) * tp[:, 0, :, None]
        Jg, w_depth = self._depths(T, coef, gc, gT)
        J += Jg
        worst = max(worst, w_dir, w_depth)
        if self.extra:
            Je, w_extra = self._extra(T, coef, gc, gT)
            J += Je
            worst = max(worst, w_extra)
        self.last_worst = worst
        # gate crossings: v . n >= CROSSING_COS |v| at each rectangle gate's passage
        Jc, gc, gT = self._crossings(T, coef, gc, gT)
        J += Jc
        Js, gc, gT = self._slabs(T, coef, gc, gT)
        J += Js
        # adjoint: G = M^-T dJ/dc; dJ/db = G; dJ/dT -= G_rows . d(M rows)/dT c
        G = sysm.solve(gc.reshape(-1, 3), trans=1)
        rows, order, piece = sysm.end_row, sysm.end_order, sysm.end_piece
        ends = self._end_values(T, coef, piece, order + 1)  # (R, 3) derivative order+1 at end
        gT -= np.bincount(piece, np.einsum("ra,ra->r", G[rows], ends), minlength=N)
        grad = np.zeros_like(x)
        grad[:N] = gT * T * ((x[:N] > LOG_T_MIN) & (x[:N] < LOG_T_MAX))
        jrows = 4 + 8 * np.arange(N - 1)
        jp = course.junction_passage
        gpts = np.zeros((course.P, 3))
        is_pass = jp >= 0
        np.add.at(gpts, jp[is_pass], G[jrows[is_pass]])
        n = sysm.n
        if course.hover:
            grad[course.o_tail:] = G[n - 4]
        else:
            gpts[-1] += G[n - 4]
            grad[course.o_tail:] = G[n - 3:n].ravel()
        grad[course.o_free:course.o_tail] = G[jrows[course.free_junctions]].ravel()
        gxi = np.einsum("pa,pak->pk", gpts, jacs)  # (P, 3)
        grad[course.o_xi:course.o_free] = gxi[course.xi_rows, course.xi_cols]
        return J, grad

    def takeoff_flags(self, piece: np.ndarray, s: FloatArray) -> np.ndarray:
        """Per sample, which take-off rules hold (bit 0 ground, bit 1 walls): in the first
        segment before ``takeoff_until_s`` (on ``durations_s``, the round's)."""
        T = self.durations_s
        t = np.concatenate(([0.0], np.cumsum(T)[:-1]))[piece] + s * T[piece]
        first = piece < self.course.first_pieces
        tg, tw = self.takeoff_until_s
        return ((first & (t < tg)).astype(np.int64)
                | (2 * (first & (t < tw))).astype(np.int64))

    def set_takeoff(self, x: FloatArray) -> None:
        """The take-off rules' end times on the line ``x`` (as the check finds them): the
        first regular sample of the first segment that keeps the clearance from the ground
        (walls), or the segment's end; 0 where the start already keeps it."""
        T, coef = self.coefficients(x)
        self.durations_s = T
        geo, K = self.geometry, self.course.first_pieces
        X = self.samples(T[:K], coef[:K], 1)[0].reshape(-1, 3)  # the first segment's points
        t = (np.concatenate(([0.0], np.cumsum(T[:K])[:-1]))[:, None]
             + self.s[None, :] * T[:K, None]).ravel()
        end = float(T[:K].sum())
        ends = []
        for near, ok in ((geo.ground_req_first < geo.req, X[:, 2] >= geo.req),
                         (geo.wall_req_first < geo.wall_req,
                          arena_clearance(X, geo.lower, geo.upper) >= geo.wall_req)):
            ends.append(0.0 if not near else float(t[np.argmax(ok)]) if ok.any() else end)
        self.takeoff_until_s = (ends[0], ends[1])
        self.first = self.takeoff_flags(self._grid_piece, self._grid_s)

    def set_extra(self, touch: tuple[np.ndarray, FloatArray, FloatArray],
                  bodies: tuple[np.ndarray, FloatArray, FloatArray]) -> None:
        """Extra penalty samples, each (piece, normalised time s, fraction w of its piece's
        duration it stands for): ``touch`` for every penalty (the touch-ups, where the check
        found a violation between the regular samples), ``bodies`` for the frames and
        obstacles only (dense along the path near bodies)."""
        self.extra = [g for g in (_Samples(*touch, self.takeoff_flags, True),
                                  _Samples(*bodies, self.takeoff_flags, False))
                      if g.piece.size]

    def _extra(self, T: FloatArray, coef: FloatArray, gc: FloatArray, gT: FloatArray
               ) -> tuple[float, float]:
        """The extra samples' penalty (added into gc, gT in place) and their largest excess."""
        J, worst = 0.0, -np.inf
        mu = self.mu
        e = np.arange(NCOEF)
        for g in self.extra:
            pc, s, w = g.piece, g.s, g.w
            Tp = T[pc]
            orders = g.B.shape[0]
            ct = coef[pc] * (Tp[:, None] ** e)[:, :, None]  # (E, 8, 3)
            X = np.einsum("oel,ela->oea", g.B, ct)
            X *= (Tp[None, :] ** -np.arange(orders)[:, None])[:, :, None]
            if g.full:
                phi, d, w_g = self._pointwise(X, g.first)
            else:
                phi, d0, d1, w_g = self.geometry.body_excess(X[0], X[1])
                d = np.stack([d0, d1])
            worst = max(worst, w_g)
            wT = Tp * w
            dot = np.einsum("oea,oea->e", d, X[1:d.shape[0] + 1])
            gT[g.run_piece] += mu * np.add.reduceat(w * phi + wT * dot * s, g.runs)
            go = np.zeros((pc.size, NCOEF, 3))
            for o in range(d.shape[0]):
                go += (g.B[o] * Tp[:, None] ** (e - o))[:, :, None] \
                    * (wT[:, None] * d[o])[:, None, :]
            gc[g.run_piece] += mu * np.add.reduceat(go, g.runs, axis=0)
            J += mu * float(wT @ phi)
        return J, worst

    def snap_energy(self, T: FloatArray, coef: FloatArray) -> tuple[float, FloatArray]:
        """The integral of the squared snap over all pieces and its gradient in the
        coefficients (N, 8, 3): per piece ``sum_axes c~^T Qs c~ / T^7`` with ``c~ = c T^l``
        (the coefficients on normalised time)."""
        powT = T[:, None] ** np.arange(NCOEF)
        ct = coef * powT[:, :, None]
        Qc = np.einsum("lm,nma->nla", self.Qs, ct)
        E = float(np.sum(np.einsum("nla,nla->n", ct, Qc) / T**7))
        return E, 2.0 * Qc * (powT / T[:, None] ** 7)[:, :, None]

    def _end_values(self, T: FloatArray, coef: FloatArray, piece: np.ndarray,
                    order: np.ndarray) -> FloatArray:
        """Derivative ``order[r]`` of piece ``piece[r]`` at its end, (R, 3)."""
        e = np.arange(NCOEF)[None, :] - order[:, None]
        ff = _FF[np.minimum(order, NCOEF - 1)]
        pw = np.where(e >= 0, T[piece][:, None] ** np.maximum(e, 0), 0.0) * ff
        pw[order >= NCOEF] = 0.0
        return np.einsum("rl,rla->ra", pw, coef[piece])

    def _crossings(self, T: FloatArray, coef: FloatArray, gc: FloatArray, gT: FloatArray
                   ) -> tuple[float, FloatArray, FloatArray]:
        """Penalty on crossing a rectangle gate the wrong way or too sideways:
        ``h(CROSSING_COS - v.n / |v|)`` at every rectangle gate's passage."""
        pieces, normals = self._cross_pieces, self._cross_normals
        if pieces.size == 0:
            return 0.0, gc, gT
        Ti = T[pieces]
        b1, b2 = _end_rows(Ti, 1), _end_rows(Ti, 2)
        cp = coef[pieces]
        v = np.einsum("rl,rla->ra", b1, cp)
        acc = np.einsum("rl,rla->ra", b2, cp)
        sp = np.maximum(np.linalg.norm(v, axis=1), 1e-3)
        vh = v / sp[:, None]
        cos = np.sum(vh * normals, axis=1)
        g = CROSSING_COS - cos
        # ... and, from the second round on (once the line has its shape: from the first, it
        # changes which optimum the line settles in), at a speed along the axis: a stall at
        # a gate is a poor optimum the direction alone allows (a perturbed lsy course was
        # crawled through at 0.01 m/s)
        g2 = ((CROSSING_SPEED_MPS - sp * cos) / CROSSING_SPEED_MPS if self.mu > MU_START
              else np.full(cos.shape, -1.0))
        hit, hit2 = g > 0, g2 > 0
        if not (hit.any() or hit2.any()):
            return 0.0, gc, gT
        g = np.where(hit, g, 0.0)
        g2 = np.where(hit2, g2, 0.0)
        dg_dv = -(normals - cos[:, None] * vh) / sp[:, None]
        d = (self.mu * 3.0 * g**2)[:, None] * dg_dv \
            - (self.mu * 3.0 * g2**2)[:, None] * normals / CROSSING_SPEED_MPS
        np.add.at(gc, pieces, b1[:, :, None] * d[:, None, :])
        np.add.at(gT, pieces, np.sum(d * acc, axis=1))
        return self.mu * float(np.sum(g**3) + np.sum(g2**3)), gc, gT


    def _slabs(self, T: FloatArray, coef: FloatArray, gc: FloatArray, gT: FloatArray
               ) -> tuple[float, FloatArray, FloatArray]:
        """Keep the drone inside the opening through the frame's whole slab, not only at the
        gate's plane: where the path (as its tangent at the passage) crosses the planes
        ``x = +-(depth / 2 + R)`` in gate coordinates, its lateral position must be within
        the opening shrunk by ``R`` (the sampled frame penalty can step over a slab crossed
        in 30 ms)."""
        pieces = self._cross_pieces
        if pieces.size == 0:
            return 0.0, gc, gT
        Ti = T[pieces]
        b0, b1, b2, b3 = (_end_rows(Ti, o) for o in range(4))
        cp = coef[pieces]
        q = np.einsum("rl,rla->ra", b0, cp)
        v = np.einsum("rl,rla->ra", b1, cp)
        acc = np.einsum("rl,rla->ra", b2, cp)
        jerk = np.einsum("rl,rla->ra", b3, cp)
        R = self._slab_rot
        ql = np.einsum("rij,ri->rj", R, q - self._slab_centre)  # gate coordinates
        vl = np.einsum("rij,ri->rj", R, v)
        al = np.einsum("rij,ri->rj", R, acc)
        sp = np.linalg.norm(v, axis=1)
        spc = np.maximum(sp, 1e-3)
        vx = np.maximum(vl[:, 0], CROSSING_COS * spc)
        clipped = vl[:, 0] < vx
        h, scale = self._slab_depth, self._slab_scale
        J = 0.0
        dq = np.zeros_like(ql)
        dv = np.zeros_like(vl)
        da = np.zeros_like(al)
        for k in (1, 2):
            half = self._slab_half[:, k - 1]
            for side in (1.0, -1.0):
                # the lateral position where the path meets the plane x = side * h:
                # q + v dt + a dt^2 / 2 with dt = side * h / vx
                lat = ql[:, k] + side * h * vl[:, k] / vx + 0.5 * h * h * al[:, k] / vx**2
                dlat_dvx = -side * h * vl[:, k] / vx**2 - h * h * al[:, k] / vx**3
                for sign in (1.0, -1.0):
                    g = np.maximum((sign * lat - half) / scale, 0.0)
                    if not np.any(g > 0):
                        continue
                    J += self.mu * float(np.sum(g**3))
                    dh = self.mu * 3.0 * g**2 / scale * sign  # dJ/dlat
                    dq[:, k] += dh
                    dv[:, k] += dh * side * h / vx
                    da[:, k] += dh * 0.5 * h * h / vx**2
                    dvx = dh * dlat_dvx
                    dv[:, 0] += np.where(clipped, 0.0, dvx)
                    # clipped: vx = CROSSING_COS |v|, so dvx/dvl = CROSSING_COS vl / |v|
                    dv += np.where(clipped, dvx * CROSSING_COS / spc, 0.0)[:, None] * vl
        if J == 0.0:
            return 0.0, gc, gT
        dq_w = np.einsum("rij,rj->ri", R, dq)  # back to world
        dv_w = np.einsum("rij,rj->ri", R, dv)
        da_w = np.einsum("rij,rj->ri", R, da)
        np.add.at(gc, pieces, b0[:, :, None] * dq_w[:, None, :] + b1[:, :, None] * dv_w[:, None, :]
                  + b2[:, :, None] * da_w[:, None, :])
        np.add.at(gT, pieces, np.sum(dq_w * v + dv_w * acc + da_w * jerk, axis=1))
        return J, gc, gT


# ---------------------------------------------------------------------------------------------
# Driver.


def _initial_guess(course: _Course, initial: Trajectory | None, limits: VehicleLimits
                   ) -> FloatArray:
    """x from a trajectory through the same passages (its segment times and its positions
    at the piece junctions), or from straight lines at a speed the vehicle can reach."""
    S = course.S
    K = np.array(course.pieces)
    x = np.zeros(course.size)
    pts = np.array([p.centre for p in course.passages])
    seg = np.repeat(np.arange(S), K - 1)  # the segment of every free junction
    frac = (np.arange(seg.size) - np.repeat(np.cumsum(K - 1) - (K - 1), K - 1) + 1) / K[seg]
    if initial is not None and initial.segment_durations_s.size == S:
        seg_T = np.asarray(initial.segment_durations_s, dtype=float)
        starts = np.asarray(initial.segment_starts_s, dtype=float)
        t_pass = starts + seg_T
        pts = initial.evaluate(t_pass[:course.P])
        t_j = starts[seg] + seg_T[seg] * frac
        free = initial.evaluate(t_j) if t_j.size else np.zeros((0, 3))
        end_state = initial.evaluate_up_to(initial.duration_s, 3)  # (4, 3)
        end = end_state[0]
    else:
        tail = [course.hover_point[None]] if course.hover_point is not None else []
        knots = np.vstack([course.p0[None], pts, *tail])
        lengths = np.linalg.norm(np.diff(knots, axis=0), axis=1)
        accel = 0.5 * (limits.max_thrust_mps2 - GRAVITY_MPS2)
        speed = np.minimum(limits.max_speed_mps * 0.5, np.sqrt(accel * np.maximum(lengths,
                                                                                 0.1)))
        seg_T = np.maximum(lengths / np.maximum(speed, 0.5), 0.2)
        free = knots[seg] + frac[:, None] * np.diff(knots, axis=0)[seg]
        end = knots[-1]
    x[:course.N] = np.log(np.repeat(seg_T / K, K))
    x[course.o_xi:course.o_free] = course.initial_xi(pts)
    x[course.o_free:course.o_tail] = free.ravel()
    if course.hover:
        x[course.o_tail:] = end if initial is not None else course.hover_point
    elif initial is not None:
        x[course.o_tail:] = end_state[1:].ravel()
    else:
        x[course.o_tail:] = 0.0
    return x


AROUND_STEP_S = 0.005  # the start is searched for backward passes at this step
AROUND_EXTRA_M = 0.1  # an around-the-frame junction this far beyond the frame and the box


def _around_frames(obj: _Objective, x: FloatArray, clearance: ClearanceConfig) -> FloatArray:
    """x with the free junctions of every segment whose start passes a rectangle gate's
    opening box backwards moved around that gate's frame (the no-backward rule's start).

    A start that turns back through the opening it has just passed (the within-limits plan
    of a perturbed lsy 2025/26 course, whose next gate is behind) is a trap for the penalty:
    leaving the box sideways means crossing the frame. The segment's free junctions are
    put on a line beside the frame, from ``box depth + AROUND_EXTRA_M`` in front of the gate's
    plane to as far behind it, on the side (gate y or z, either sign; never into the ground)
    that its start and end points lean to; the optimiser takes it from there."""
    course = obj.course
    gates = [g for g in course.track.gates if not g.is_sphere]  # obj's opening boxes' gates
    if obj._box_rot.shape[0] == 0 or course.free_junctions.size == 0:
        return x
    traj = _trajectory(obj, x)
    T = np.exp(x[:course.N])
    piece_starts = np.concatenate(([0.0], np.cumsum(T)))
    K = np.array(course.pieces)
    first_piece = np.concatenate(([0], np.cumsum(K)[:-1]))
    seg_of_free = np.repeat(np.arange(course.S), K - 1)
    free = x[course.o_free:course.o_tail].reshape(-1, 3).copy()
    moved = False
    for s_idx in range(course.S):
        rows = np.flatnonzero(seg_of_free == s_idx)
        if rows.size == 0:
            continue
        t0 = piece_starts[first_piece[s_idx]]
        t1 = piece_starts[first_piece[s_idx] + K[s_idx]]
        t = np.arange(t0, t1, AROUND_STEP_S)
        if t.size < 2:
            continue
        P, V = traj.evaluate_up_to(t, 1)
        for k, g in enumerate(gates):  # the opening boxes of the no-backward rule
            R, c, half = obj._box_rot[k], obj._box_centre[k], obj._box_half[k]
            loc = (P - c) @ R
            inside = np.all(np.abs(loc) <= half, axis=1)
            if not np.any(inside & (V @ R[:, 0] < 0.0)):
                continue
            ends = (np.array([P[0], P[-1]]) - c) @ R  # in the gate's frame
            lean = ends.sum(axis=0)
            reach = [0.5 * g.width_m + g.border_m, 0.5 * g.height_m + g.border_m]
            best: tuple[float, int, float] | None = None
            for axis in (1, 2):
                for sign in (1.0, -1.0):
                    off = sign * (reach[axis - 1] + clearance.required_m + AROUND_EXTRA_M)
                    if c[2] + off * R[2, axis] < clearance.required_m + AROUND_EXTRA_M:
                        continue  # not into the ground
                    score = sign * lean[axis] / reach[axis - 1]
                    if best is None or score > best[0]:
                        best = (score, axis, off)
            if best is None:
                continue
            _, axis, off = best
            ahead = half[0] + AROUND_EXTRA_M
            xs = np.linspace(ahead, -ahead, rows.size) if rows.size > 1 else np.zeros(1)
            for r, xl in zip(rows, xs, strict=True):
                local = np.zeros(3)
                local[0], local[axis] = xl, off
                local[3 - axis] = float(np.clip(np.mean(ends[:, 3 - axis]), -half[3 - axis],
                                                half[3 - axis]))
                free[r] = c + R @ local
            moved = True
            break
    if not moved:
        return x
    out = x.copy()
    out[course.o_free:course.o_tail] = free.ravel()
    return out


def optimise_race_line(track: Track, limits: VehicleLimits, clearance: ClearanceConfig,
                       options: RaceOptions | None = None, *,
                       hover_point: FloatArray | None = None, initial: Trajectory | None = None,
                       progress: Progress | None = None, touch_up: bool = True,
                       prelude: bool = True,
                       trace: Callable[[str], None] | None = None) -> RaceLine:
    """The race line through ``track`` (a start pose required: the flight starts there at
    rest), ending at rest at ``hover_point`` (None: at the last passage, any velocity).

    ``initial`` (a trajectory through the same passages, e.g. the within-limits plan) warm
    starts it; ``progress`` is called after every iteration (see :data:`Progress`);
    ``touch_up=False`` skips the certification rounds, ``prelude=False`` the one-piece
    prelude; ``trace`` gets a line per round (for diagnostics).
    """
    options = options or RaceOptions()
    if track.start is None:
        raise InvalidOptionError("the race line needs a start pose (use with_effective_start)")
    n_segments = len(track.passages) + (1 if hover_point is not None else 0)
    detours = (initial is not None and initial.pieces is not None
               and len(initial.pieces) == n_segments and max(initial.pieces) > 1)
    if options.pieces > 1 and prelude:
        # Pieces continuation: a one-piece line first (quick, few variables), then the
        # K-piece line from it; started from straight lines, K pieces at once stall early.
        first_budget = max(100, options.budget // PRELUDE_SHARE)
        # Two starts when a warm start is given: it, and straight lines at a reachable speed
        # (a slow warm start can hold the line in a worse optimum: the 7-gate Split-S from
        # the within-limits plan ends 10 % slower). The better one-piece line goes on.
        starts = [initial, None] if initial is not None else [None]
        ones = []
        for k, start in enumerate(starts):
            one = optimise_race_line(
                track, limits, clearance,
                replace(options, pieces=1, max_iterations=first_budget),
                hover_point=hover_point, initial=start, touch_up=False, prelude=False,
                progress=_scaled_progress(progress, 0.2 * k / len(starts), 0.2 / len(starts)))
            if one.cancelled:
                return one
            ones.append(one)
        first_budget *= len(starts)
        one = min(ones, key=lambda r: (r.max_excess > PRELUDE_EXCESS
                                       or _inside_a_body(track, r, clearance), r.lap_time_s))
        inside = _inside_a_body(track, one, clearance)
        rest = optimise_race_line(
            track, limits, clearance,
            replace(options, max_iterations=max(1, options.budget - first_budget)),
            hover_point=hover_point, initial=initial if inside else one.trajectory,
            touch_up=touch_up,
            progress=_scaled_progress(progress, 0.2, 0.8), prelude=False, trace=trace)
        return replace(rest, iterations=rest.iterations + one.iterations,
                       evaluations=rest.evaluations + one.evaluations)
    pieces = None
    if detours and (options.pieces > 1 or not prelude):
        # at least the warm start's pieces (its detours), K where it has fewer
        assert initial is not None and initial.pieces is not None
        pieces = tuple(max(options.pieces, k) for k in initial.pieces)
    course = _Course(track, clearance, options, hover_point, pieces)
    margins = options.margins(limits, track, clearance)
    geometry = _Geometry(track, clearance, margins)
    obj = _Objective(course, limits, geometry, options, margins)
    x = _initial_guess(course, initial, limits)
    if margins.gate_depth:
        x = _around_frames(obj, x, clearance)
    T0, coef0 = obj.coefficients(x)
    E0 = obj.snap_energy(T0, coef0)[0]
    obj.w_energy = ENERGY_WEIGHT * float(T0.sum()) / max(E0, 1e-9)
    iterations = 0
    cancelled = False
    rounds = 0
    budget = options.budget
    shares = np.array(ROUND_SHARES) / sum(ROUND_SHARES)
    per_round = np.maximum(25, (budget * shares).astype(int))
    done_before = np.concatenate(([0.0], np.cumsum(shares)))

    class _Stop(Exception):
        pass

    def callback(xk: FloatArray) -> None:
        nonlocal iterations, cancelled
        iterations += 1
        if progress is not None:
            frac = min(0.99, done_before[rounds - 1] + shares[rounds - 1]
                       * min(1.0, iterations_in_round[0] / per_round[rounds - 1]))
            lap = float(np.exp(xk[:course.lap_pieces]).sum())
            if progress(frac, f"round {rounds}, lap {lap:.2f} s") is False:
                cancelled = True
                raise StopIteration
        iterations_in_round[0] += 1

    iterations_in_round = [0]
    bounds = [(LOG_T_MIN, LOG_T_MAX)] * course.N + [(None, None)] * (course.size - course.N)
    best = x
    touch: tuple[np.ndarray, FloatArray, FloatArray] = (np.zeros(0, int), np.zeros(0),
                                                         np.zeros(0))
    for rounds in range(1, MU_ROUNDS + 1):
        iterations_in_round[0] = 0
        _resample(obj, best, touch)
        res = minimize(obj, best, jac=True, method="L-BFGS-B", bounds=bounds,
                       callback=callback,
                       options={"maxiter": int(min(per_round[rounds - 1],
                                                   max(1, budget - iterations))),
                                "maxcor": 20, "ftol": 1e-12, "gtol": 1e-8})
        best = res.x
        obj(best)
        if trace is not None:
            trace(f"round {rounds} mu {obj.mu:.0e} nit {res.nit} worst {obj.last_worst:.4f} "
                  f"lap {float(np.exp(best[:course.lap_pieces]).sum()):.3f} {res.message}")
        if cancelled or iterations >= budget:
            break
        if obj.last_worst <= options.tolerance:
            break
        obj.mu *= MU_GROWTH
    touch_ups = 0
    if touch_up and not cancelled:
        for _ in range(TOUCH_UPS):
            report = check_feasibility(_trajectory(obj, best), limits, track=track,
                                       clearance=clearance)
            if report.feasible:
                break
            touch = _samples_at(obj, best, report.violations, touch)
            _resample(obj, best, touch)
            touch_ups += 1
            res = minimize(obj, best, jac=True, method="L-BFGS-B", bounds=bounds,
                           options={"maxiter": min(TOUCH_UP_ITERATIONS, max(50, budget // 4)),
                                    "maxcor": 20, "ftol": 0.0, "gtol": 1e-10})
            iterations += res.nit
            best = res.x
            if trace is not None:
                trace(f"touch-up {touch_ups}: {len(report.violations)} violations, "
                      f"{sum(g.piece.size for g in obj.extra)} extra samples, nit {res.nit} "
                      f"{res.message}")
    obj(best)
    traj = _trajectory(obj, best)
    peak, floor = rotor_loads(traj, limits)
    return RaceLine(traj, float(traj.gate_times_s[-1]), iterations, obj.evaluations,
                    rounds, float(obj.last_worst), cancelled, touch_ups, peak, floor, margins)


def _scaled_progress(progress: Progress | None, start: float, share: float
                     ) -> Progress | None:
    """``progress`` for a stage that covers ``[start, start + share]`` of the whole."""
    if progress is None:
        return None
    outer = progress

    def scaled(fraction: float, message: str) -> bool | None:
        return outer(start + share * fraction, message)
    return scaled


def _inside_a_body(track: Track, line: RaceLine, clearance: ClearanceConfig) -> bool:
    """Whether the line's centre goes inside the ground, a wall, a frame or an obstacle."""
    points = line.trajectory.sample(PRELUDE_CHECK_DT_S)[1]
    return bool(float(static_clearance(track, points, clearance).min()) < 0.0)


def _trajectory(obj: _Objective, x: FloatArray) -> Trajectory:
    """The race line at variables ``x`` as a Trajectory (``pieces`` per segment; its cost
    the integral of the squared snap, as the minimum-snap plans')."""
    course = obj.course
    T, coef = obj.coefficients(x)
    snap = obj.snap_energy(T, coef)[0]
    return Trajectory(T, coef.transpose(0, 2, 1),
                      np.cumsum(T)[course.segment_end_piece[:course.P]], cost=snap,
                      pieces=course.pieces)


def _samples_at(obj: _Objective, x: FloatArray, violations: Sequence[Violation],
                kept: tuple[np.ndarray, FloatArray, FloatArray]
                ) -> tuple[np.ndarray, FloatArray, FloatArray]:
    """Dense samples (piece, s, weight) over every violation's interval (padded), with the
    ones ``kept`` from before, whose weight grows ``TOUCH_UP_GROWTH`` times (a violation the
    last touch-up did not clear weighs more in the next)."""
    T, _ = obj.coefficients(x)
    starts = np.concatenate(([0.0], np.cumsum(T)[:-1]))
    end = float(starts[-1] + T[-1])
    pieces, ss, ws = [kept[0]], [kept[1]], [kept[2] * TOUCH_UP_GROWTH]
    for v in violations:
        pad = max(TOUCH_UP_PAD_S, v.t_end_s - v.t_start_s)
        t = np.arange(max(0.0, v.t_start_s - pad), min(end, v.t_end_s + pad),
                      TOUCH_UP_SPACING_S)
        if t.size == 0:
            continue
        pc = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, T.size - 1)
        pieces.append(pc)
        ss.append(np.clip((t - starts[pc]) / T[pc], 0.0, 1.0))
        ws.append(np.full(t.size, TOUCH_UP_WEIGHT))
    return np.concatenate(pieces), np.concatenate(ss), np.concatenate(ws)


def _resample(obj: _Objective, x: FloatArray,
              touch: tuple[np.ndarray, FloatArray, FloatArray]) -> None:
    """The extra samples for the next round: the touch-ups' ``touch`` and, with frames or
    obstacles, samples every ``BODY_SPACING`` of the clearance along each piece's current
    path that passes near a body (a thin body, a floor 5 cm thick, cannot slip between two
    samples)."""
    obj.set_takeoff(x)
    pieces: list[np.ndarray] = []
    ss: list[FloatArray] = []
    ws: list[FloatArray] = []
    if obj.geometry.has_bodies:
        T, coef = obj.coefficients(x)
        X = obj.samples(T, coef, 2)
        speed = np.linalg.norm(X[1], axis=-1)  # (N, samples)
        length = T * (speed @ obj.omega)
        # Only pieces that pass near a body: a body the path goes through lies within half
        # the largest gap between two regular samples of one of them.
        gap = np.linalg.norm(np.diff(X[0], axis=1), axis=-1).max(axis=1)
        near = obj.geometry._bodies_min(X[0].reshape(-1, 3)).reshape(T.size, -1).min(axis=1)
        n = np.clip(np.ceil(length / (BODY_SPACING * obj.geometry.req)), 1,
                    MAX_BODY_SAMPLES).astype(int)
        n[near > obj.geometry.req + obj.geometry.buffer + gap] = 0
        pc = np.repeat(np.arange(T.size), n)
        starts = np.concatenate(([0], np.cumsum(n)[:-1]))
        k = np.arange(pc.size) - starts[pc]
        pieces.append(pc)
        ss.append((k + 0.5) / n[pc])
        ws.append(1.0 / n[pc])
    body = ((np.concatenate(pieces), np.concatenate(ss), np.concatenate(ws)) if pieces
            else (np.zeros(0, int), np.zeros(0), np.zeros(0)))
    obj.set_extra(touch, body)
