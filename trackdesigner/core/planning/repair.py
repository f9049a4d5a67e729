"""Repair of a path that hits something: half-spaces and pieces added to the fixed-time QP
until the continuous-time clearance check (:mod:`~.clearance`) passes.

The fast QP (:mod:`~.minsnap`) knows the gates' centres and directions, not the ground, the
frames or the obstacles. :func:`repaired_solve` solves it, checks the result
(:func:`~.clearance.check_clearance`) and, for every violation, samples the offending stretch
and adds half-spaces that move those samples off the body (one direction across the path per
contact, :func:`~.clearance.contact_half_spaces`; exact rows for the flight volume,
:func:`volume_rows`), asking for ``r + margin + buffer``. The segments that violate are split
into pieces joined at free junctions (a quintic between two fixed gate states has almost no
freedom to bend). The QP with rows is solved exactly (:meth:`~.minsnap.MinSnapPlanner.solve`
with ``rows``: a least-distance problem by NNLS). Where the rounds still leave contacts, a
guide (:mod:`~.guide`: the shortest free path on an occupancy grid) is imposed on the
segments still hit, and the rounds go on from there.

Rows are kept in normalised time (segment, tau), so a :class:`RepairingPlanner` carries them
from one solve to the next while the timing loop changes the durations. What cannot be
cleared is returned as the least-bad round with its violations; the pipeline reports them
(``flyable: false``, the first one naming its segment and rule) and ``solve`` refuses it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from trackdesigner.core.errors import InvalidOptionError, PlanningError
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.planning.clearance import (
    ClearanceConfig,
    check_clearance,
    contact_half_spaces,
    flight_volume,
    nearest_gate_to_walls,
)
from trackdesigner.core.planning.feasibility import Violation, ViolationKind
from trackdesigner.core.planning.guide import Grid, guide_path, occupancy
from trackdesigner.core.planning.minsnap import HalfSpaces, MinSnapPlanner, Solution
from trackdesigner.core.planning.trajectory import Trajectory, arc_length_m
from trackdesigner.core.track.model import Track

REPAIR_ROUNDS = 8
BUFFER_MARGINS = 1.0  # rows ask for r + margin + this many margins
ROWS_PER_RUN_MIN, ROWS_PER_RUN_MAX = 6, 48
PAD_FRACTION = 0.25  # each violation is sampled this fraction of its length beyond its ends
MAX_ROWS = 4000
MAX_PIECES = 8
DETOUR_LIMIT = 1.5  # an unfinished repair's path may be at most this much longer
VOLUME_SAMPLES = 24  # rows per segment that keep the path above the ground and in the arena
TAKEOFF_FRACTION = 0.3
VOLUME_BAND_M = 1.0


@dataclass(frozen=True, eq=False)
class RepairResult:
    """One repaired solve.

    Attributes:
        solution: The last solve (its trajectory keeps the clearance if ``violations`` is
            empty).
        rows: Every half-space used (to carry into the next solve).
        pieces: The pieces per segment used.
        rounds: Solves made (1: the plain QP was already clear).
        violations: What the last check still found (empty: repaired, or nothing to repair).
    """

    solution: Solution
    rows: HalfSpaces
    pieces: tuple[int, ...]
    rounds: int
    violations: tuple[Violation, ...]


def volume_rows(course: Track, traj: Trajectory, target_m: float) -> HalfSpaces:
    """The flight volume as exact half-spaces at ``VOLUME_SAMPLES`` points of every segment:
    ``z >= target_m`` (the ground) and ``target_m`` inside every wall and the ceiling of the
    arena (or the track's bounds without one; a gate the track puts nearer a wall lowers that
    to the gate's clearance). The volume is convex, so these rows need no
    linearisation; sampled densely they keep the path in where rows at the contacts alone let
    it swing out between them. Only samples the path has within ``VOLUME_BAND_M`` of a face
    get that face's row. A start closer than ``target_m`` to the ground or a wall (a
    take-off) leaves that body's rows out of the first ``TAKEOFF_FRACTION`` of the first
    segment, where the start holds the path."""
    starts, lengths = traj.segment_starts_s, traj.segment_durations_s
    n_seg = starts.size
    tau = (np.arange(VOLUME_SAMPLES) + 0.5) / VOLUME_SAMPLES
    seg = np.repeat(np.arange(n_seg), tau.size)
    tt = np.tile(tau, n_seg)
    lower, upper = flight_volume(course)
    start = np.array(course.start.position) if course.start is not None else None
    faces = [(np.array([0.0, 0.0, 1.0]), target_m, start is not None and start[2] < target_m)]
    near = nearest_gate_to_walls(course, lower, upper)  # a gate near a wall: its clearance
    wall = min(target_m, near) if near is not None else target_m
    for axis in range(3):
        e = np.zeros(3)
        e[axis] = 1.0
        if axis < 2:
            low = start is not None and start[axis] - lower[axis] < wall
            faces.append((e, float(lower[axis]) + wall, low))
        high = start is not None and upper[axis] - start[axis] < wall
        faces.append((-e, -float(upper[axis]) + wall, high))
    # Only where the path comes near a face (the rest would be inactive rows that slow the
    # solve): its samples within VOLUME_BAND_M of the face's bound.
    p = traj.evaluate(starts[seg] + tt * lengths[seg])
    parts = []
    for normal, offset, near_start in faces:
        keep = p @ normal - offset < VOLUME_BAND_M
        if near_start:
            keep &= ~((seg == 0) & (tt < TAKEOFF_FRACTION))
        k = int(keep.sum())
        parts.append(HalfSpaces(seg[keep], tt[keep], np.tile(normal, (k, 1)),
                                np.full(k, offset)))
    return HalfSpaces.concat(parts)


GUIDE_BOX_M = 0.15  # the pieces pass within this (per axis) of the guide's points
GUIDE_STEP_M = 0.4  # the guide's points, at most this far apart along it
GUIDE_PIECE_M = 1.5  # a guided segment gets a piece per this much of its guide ...
GUIDE_MAX_PIECES = 24  # ... up to this many


def guide_rows(traj: Trajectory, violations: list[Violation], grid: Grid
               ) -> tuple[HalfSpaces, dict[int, int]] | None:
    """Box rows that make each violating segment follow the free path on ``grid`` between
    its ends: points every ``GUIDE_STEP_M`` along the shortened guide, each at the segment's
    normalised time of its share of the guide's length, within ``GUIDE_BOX_M`` per axis.
    Returns the rows and, per segment guided, its pieces (one per ``GUIDE_PIECE_M`` of the
    guide, at least ``MAX_PIECES``, at most ``GUIDE_MAX_PIECES``); None when no segment has
    a guide that differs from the straight line."""
    starts = traj.segment_starts_s
    ends = np.append(starts[1:], traj.duration_s)
    segs: dict[int, int] = {}
    parts = []
    for s in sorted({v.segment for v in violations if v.segment is not None}):
        a, b = traj.evaluate(float(starts[s])), traj.evaluate(float(ends[s]))
        path = guide_path(grid, a, b)
        if path is None or len(path) <= 2:
            continue
        legs = np.linalg.norm(np.diff(path, axis=0), axis=1)
        total = float(legs.sum())
        n = max(2, math.ceil(total / GUIDE_STEP_M))
        f = np.linspace(0.0, 1.0, n + 1)[1:-1]
        cum = np.concatenate(([0.0], np.cumsum(legs))) / total
        pts = np.stack([np.interp(f, cum, path[:, k]) for k in range(3)], axis=1)
        for axis in range(3):
            e = np.zeros(3)
            e[axis] = 1.0
            for sign in (1.0, -1.0):
                parts.append(HalfSpaces(np.full(f.size, s), f, np.tile(sign * e, (f.size, 1)),
                                        sign * pts[:, axis] - GUIDE_BOX_M))
        segs[s] = int(np.clip(math.ceil(total / GUIDE_PIECE_M), MAX_PIECES, GUIDE_MAX_PIECES))
    if not parts:
        return None
    return HalfSpaces.concat(parts), segs


def penetration(violations: list[Violation]) -> float:
    """How badly a path hits things: the summed depth of its violations (m)."""
    return float(sum(v.limit - v.worst_value for v in violations))


def violation_times(traj: Trajectory, violations: list[Violation], spacing_m: float
                    ) -> list[FloatArray]:
    """Sample times (s) over each violation, padded by ``PAD_FRACTION`` of its length, about
    ``spacing_m`` of path apart (``ROWS_PER_RUN_MIN``-``ROWS_PER_RUN_MAX`` per violation)."""
    out = []
    for v in violations:
        length = max(v.t_end_s - v.t_start_s, 1e-3)
        lo = max(0.0, v.t_start_s - PAD_FRACTION * length)
        hi = min(traj.duration_s, v.t_end_s + PAD_FRACTION * length)
        mid = 0.5 * (lo + hi)
        speed = float(np.linalg.norm(traj.evaluate(mid, 1)))
        n = math.ceil(speed * (hi - lo) / max(spacing_m, 1e-3)) + 1
        out.append(np.linspace(lo, hi, int(np.clip(n, ROWS_PER_RUN_MIN, ROWS_PER_RUN_MAX))))
    return out


class SolveFn(Protocol):
    """A fixed-time solve with half-space rows (:meth:`~.minsnap.MinSnapPlanner.solve`)."""

    def __call__(self, track: Track, durations_s: FloatArray, *, yaw: bool = True,
                 speed_bounds: bool = True, rows: HalfSpaces | None = None,
                 pieces: tuple[int, ...] | None = None) -> Solution: ...


def repaired_solve(plain: SolveFn, jointed: SolveFn, course: Track, durations_s: FloatArray,
                   clearance: ClearanceConfig, rows: HalfSpaces | None = None,
                   pieces: tuple[int, ...] | None = None, *, yaw: bool = True,
                   speed_bounds: bool = True, max_rounds: int = REPAIR_ROUNDS,
                   grid: Callable[[], Grid] | None = None) -> RepairResult:
    """Solve ``course`` (the planned course: its effective start included) for fixed
    ``durations_s``, adding half-spaces and pieces until the path keeps ``clearance`` from
    every body. ``plain`` solves while every segment is one piece (a planner's
    :meth:`~.minsnap.MinSnapPlanner.solve`), ``jointed`` once one has several: the junctions'
    free velocities make the paper's snap cost degenerate (C2 cubic pieces have zero snap,
    and the solver picks wild ones), so that is the planner's
    :meth:`~.minsnap.MinSnapPlanner.well_posed` one (jerk for the paper's quintics).

    Each round checks the path, adds the half-spaces of every violation and doubles the
    pieces of every segment that violates (up to ``MAX_PIECES``): a segment of the paper's
    single quintic between two fixed gate states has almost no freedom to bend around a
    frame (its only variables are the gate speeds and accelerations it shares with its
    neighbours), a free junction gives it nine. ``rows`` and ``pieces`` from an earlier solve of
    the same course are used from the first solve on. What it returns is the least-bad round
    (:func:`penetration`): a repair that cannot clear the course does not hand out a path
    worse than the one it started from.

    ``grid``: the course's occupancy grid, on demand (:mod:`~.guide`). When the rounds leave
    contacts, the segments still hit get a guide: the shortest free path between their ends
    on the grid, which their pieces must follow (:func:`guide_rows`); the rounds then go on
    from there. That reaches what bending cannot: a waypoint on the other storey of a
    two-storey arena, through a hole in the floor."""
    rows = rows if rows is not None else HalfSpaces.empty()
    n_seg = int(np.asarray(durations_s).size)
    split = list(pieces) if pieces is not None else [1] * n_seg
    target = clearance.required_m + BUFFER_MARGINS * clearance.margin_m
    spacing = 0.5 * clearance.required_m

    def solve(course: Track, durations_s: FloatArray, *, yaw: bool, speed_bounds: bool,
              rows: HalfSpaces | None, pieces: tuple[int, ...]) -> Solution:
        fn = jointed if max(pieces, default=1) > 1 else plain
        return fn(course, durations_s, yaw=yaw, speed_bounds=speed_bounds, rows=rows,
                  pieces=pieces)

    def checked(sol: Solution) -> list[Violation] | None:
        """The violations, or None for a path too long to check (a solve gone wild)."""
        try:
            return check_clearance(course, sol.trajectory, clearance)
        except InvalidOptionError:
            return None

    # The first solve computes the yaw too: when it is clear (the usual case) it is the
    # answer, with no second solve.
    sol = solve(course, durations_s, yaw=yaw, speed_bounds=speed_bounds,
                rows=rows if rows.size else None, pieces=tuple(split))
    first_sol = sol
    first = checked(sol)
    if first is None and rows.size:  # the kept rows do not suit these durations: start over
        rows, split = HalfSpaces.empty(), [1] * n_seg
        sol = first_sol = solve(course, durations_s, yaw=yaw, speed_bounds=speed_bounds,
                                rows=None, pieces=tuple(split))
        first = checked(sol)
    if first is None:
        raise PlanningError("the trajectory is too long to check its clearance: give longer "
                            "durations or a lower speed")
    found = first
    best = (penetration(found), sol, rows, tuple(split), found)
    length0 = arc_length_m(sol.trajectory)
    rounds = 1
    pinned = HalfSpaces.empty()  # the guide's rows: kept whatever else is dropped
    for stage in range(2 if grid is not None else 1):
        if stage == 1:  # the guide: a free path found on the grid, for what is still hit
            found = list(best[4])
            if not found:
                break
            assert grid is not None
            guided = guide_rows(best[1].trajectory, found, grid())
            if guided is None:
                break
            pinned, segs = guided
            split = [segs[s] if s in segs else k for s, k in enumerate(best[3])]
            try:
                sol = solve(course, durations_s, yaw=False, speed_bounds=speed_bounds,
                            rows=pinned, pieces=tuple(split))
            except PlanningError:
                break
            rows = pinned
            now = checked(sol)
            if now is None:
                break
            found = now
            length0 = max(length0, arc_length_m(sol.trajectory))
            if penetration(found) < best[0]:
                best = (penetration(found), sol, rows, tuple(split), found)
            budget = rounds + max_rounds
        else:
            budget = max_rounds
        while found and rounds < budget and rows.size < MAX_ROWS:
            rounds += 1
            t = violation_times(sol.trajectory, found, spacing)
            seg, tau, normal, offset = contact_half_spaces(course, sol.trajectory, clearance,
                                                           list(found), t, target)
            fresh = HalfSpaces(seg, tau, normal, offset)
            if any(v.kind in (ViolationKind.GROUND, ViolationKind.ARENA) for v in found):
                fresh = fresh.joined(volume_rows(course, sol.trajectory, target))
            grown = rows.joined(fresh)
            more = list(split)
            for v in found:
                if v.segment is not None:
                    more[v.segment] = max(split[v.segment], min(MAX_PIECES, 2 * split[v.segment]))
            if not seg.size and more == split:
                break
            try:
                sol = solve(course, durations_s, yaw=False, speed_bounds=speed_bounds,
                            rows=grown, pieces=tuple(more))
            except PlanningError:
                # The rows kept from earlier rounds were anchored where the path was then; with
                # this round's they may leave no room. Start over from this round's alone.
                try:
                    alone = pinned.joined(fresh)
                    sol = solve(course, durations_s, yaw=False, speed_bounds=speed_bounds,
                                rows=alone if alone.size else None, pieces=tuple(more))
                except PlanningError:
                    if more == split:
                        break  # no path keeps even these rows, and no segment can be split
                    split = more
                    continue
                grown = alone
            rows, split = grown, more
            now = checked(sol)
            if now is None:
                break  # gone wild: keep the best so far
            found = now
            score = penetration(found)
            # A round that still hits something is kept only if it is not a detour: a path that
            # half-clears a body by a loop three times as long is worse to show than the contact.
            sane = not found or arc_length_m(sol.trajectory) <= DETOUR_LIMIT * length0
            if score < best[0] and sane:
                best = (score, sol, rows, tuple(split), found)
    _, sol, rows, kept_split, found = best
    split = list(kept_split)
    if yaw and sol is not first_sol:
        sol = solve(course, durations_s, yaw=True, speed_bounds=speed_bounds,
                    rows=rows if rows.size else None, pieces=tuple(split))
    return RepairResult(sol, rows, tuple(split), rounds, tuple(found))


class RepairingPlanner(MinSnapPlanner):
    """A :class:`~.minsnap.MinSnapPlanner` whose every solve is a :func:`repaired_solve`
    of one course, carrying the half-spaces and pieces found so far from solve to solve (the
    timing loop re-solves with new durations; the contacts stay). Not thread-safe, like its
    base."""

    def __init__(self, base: MinSnapPlanner, course: Track, clearance: ClearanceConfig
                 ) -> None:
        super().__init__(base.options)
        self._layouts = base._layouts  # the base's layouts and warm starts, shared
        self.course = course
        self.clearance = clearance
        self.rows = HalfSpaces.empty()
        self.pieces: tuple[int, ...] | None = None
        self.last: RepairResult | None = None
        self.frozen = False  # True: solve with the kept rows and pieces, add none
        self._grid: Grid | None = None

    def grid(self) -> Grid:
        """The course's occupancy grid at the repair's clearance (built once, on demand)."""
        if self._grid is None:
            c = self.clearance
            self._grid = occupancy(self.course, c, c.required_m + BUFFER_MARGINS * c.margin_m)
        return self._grid

    def state(self) -> tuple[int, tuple[int, ...] | None]:
        """What the kept repair is (rows kept, pieces; None for one piece each): a timing
        loop re-times only when it changed."""
        p = self.pieces
        return self.rows.size, (p if p is not None and max(p, default=1) > 1 else None)

    def solve(self, track: Track, durations_s: FloatArray, *, yaw: bool = True,
              speed_bounds: bool = True, rows: HalfSpaces | None = None,
              pieces: tuple[int, ...] | None = None) -> Solution:
        """:func:`repaired_solve` of the kept course (``track`` must be it, or the track it
        was made from); extra ``rows`` join the kept ones, ``pieces`` replace them."""
        kept = self.rows if rows is None else self.rows.joined(rows)
        jointed = self.well_posed()
        if self.frozen:
            split = pieces if pieces is not None else self.pieces
            fn = (super().solve if jointed is self or split is None or max(split) == 1
                  else jointed.solve)
            try:
                return fn(track, durations_s, yaw=yaw, speed_bounds=speed_bounds,
                          rows=kept if kept.size else None, pieces=split)
            except PlanningError:  # these durations leave the kept rows no room: without
                return fn(track, durations_s, yaw=yaw, speed_bounds=speed_bounds,
                          pieces=split)
        result = repaired_solve(super().solve,
                                super().solve if jointed is self else jointed.solve, self.course,
                                durations_s, self.clearance,
                                kept, pieces if pieces is not None else self.pieces,
                                yaw=yaw, speed_bounds=speed_bounds, grid=self.grid)
        self.rows, self.pieces, self.last = result.rows, result.pieces, result
        return result.solution
