"""The whole planning pipeline: timing -> fixed-time solve -> feasibility -> yaw.

``plan_trajectory`` is what the CLI, the REST API and the designer call; the stages live in
:mod:`~.minsnap` (fixed-time QP), :mod:`~.timing` (durations) and :mod:`~.feasibility`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal, cast

import numpy as np

from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.planning.clearance import ClearanceConfig, passage_depths_m
from trackdesigner.core.planning.feasibility import (
    FeasibilityReport,
    ViolationKind,
    check_feasibility,
    stretch_factor_estimate,
)
from trackdesigner.core.planning.margins import certify_margins
from trackdesigner.core.planning.minsnap import (
    MAX_DURATION_S,
    MIN_DURATION_S,
    MinSnapPlanner,
    PlannerOptions,
    Solution,
    hover_point,
    segment_count,
)
from trackdesigner.core.planning.race import (
    RACE_PIECES,
    Progress,
    RaceLine,
    RaceOptions,
    optimise_race_line,
)
from trackdesigner.core.planning.repair import RepairingPlanner
from trackdesigner.core.planning.timing import (
    DEFAULT_LIMIT_MARGIN,
    LimitsTimingResult,
    Status,
    TimingResult,
    constant_speed_durations,
    optimize_durations,
    segment_lengths,
    within_limits_durations,
)
from trackdesigner.core.planning.trajectory import Trajectory, arc_length_m
from trackdesigner.core.planning.yaw import forward_yaw_coefficients
from trackdesigner.core.track.model import Track, with_effective_start
from trackdesigner.core.vehicle.params import VehicleLimits

DEFAULT_SPEED_MPS = 8.0
MAX_STRETCH_ROUNDS = 20
PLANNED_TILT_TOLERANCE_RAD = 0.5 * np.pi / 180.0
"""A race line may exceed the tilt it was planned to by this before it is slowed down, rad."""
REPAIR_TIMING_ROUNDS = 4  # timing -> repair rounds at most (then a last timing)
TIMING_MODES = ("speed", "optimize", "limits", "race")
RACE_LIMIT_MARGIN = 0.95  # the race line's default margin (the controller keeps authority)
PASS_RETRY_SPEEDS_MPS = (1.0, 2.0, 4.0)
"""Gate speed bounds of the plans made again when a plan passes a gate without going
through: its path only touches the gate's plane and turns back (less than the drone's
clearance beyond or behind it; the TOGT Split-S's lower gate: 0.1 mm at 0.19 m/s, and the MPC
stayed 2 cm short). In turn until a plan goes through every gate; each is kept when it goes
deeper than the best so far and is flyable where the first plan was (the first not flyable
one ends the search: a faster pass only hits more). Perturbed AlphaPilot gates needed 2 m/s
where 1 m/s still left 7-19 cm."""
PASS_RETRY_SPEED_MPS = PASS_RETRY_SPEEDS_MPS[0]
RACE_RETRY_DEPTH_M = 0.05  # a race line this close to clear is planned once more, wider
__all__ = ["DEFAULT_LIMIT_MARGIN", "DEFAULT_SPEED_MPS", "RACE_LIMIT_MARGIN", "TIMING_MODES",
           "PlanResult", "TimingSpec", "choose_durations", "plan_trajectory"]


@dataclass(frozen=True)
class TimingSpec:
    """How segment durations are chosen.

    Attributes:
        speed_mps: Constant speed along the straight lines (the paper); with ``optimize`` and
            neither ``alpha`` nor ``lap_time_s`` it is the target mean speed along the path.
        optimize: Optimise the durations (``cost + alpha * total time``); the same as
            ``mode="optimize"``.
        alpha: Time weight of the optimisation (cost units per second).
        lap_time_s: Target lap time of the optimisation: the total flight time, or with the
            planner's ``hover`` the time of the last passage (the braking after it not
            counted).
        mode: ``"speed"`` (constant speed, the default), ``"optimize"``, ``"limits"``: the
            fastest durations, segment by segment, within ``limit_margin`` of the vehicle's
            limits (:func:`~.timing.within_limits_durations`; ``plan_trajectory`` needs the
            limits), or ``"race"``: the lap-time-optimal race line (:mod:`~.race`: gates as
            sets, free durations and points) within ``limit_margin`` of the limits.
            ``optimize=True`` sets ``"optimize"``.
        limit_margin: Fraction of every limit the ``"limits"`` and ``"race"`` modes plan to,
            in (0, 1].
        pieces: The race line's polynomial pieces per gate segment (1-8).
        passage: The race line's gates: ``"set"`` (anywhere in the opening) or ``"centre"``.
    """

    speed_mps: float = DEFAULT_SPEED_MPS
    optimize: bool = False
    alpha: float | None = None
    lap_time_s: float | None = None
    mode: str = "speed"
    limit_margin: float = DEFAULT_LIMIT_MARGIN
    pieces: int = RACE_PIECES
    passage: str = "set"

    def __post_init__(self) -> None:
        if self.mode not in TIMING_MODES:
            raise InvalidOptionError(
                f"timing mode must be one of {', '.join(TIMING_MODES)}, got {self.mode!r}")
        if self.optimize and self.mode in ("limits", "race"):
            raise InvalidOptionError(f"give mode={self.mode!r} or optimize, not both")
        if self.optimize or self.mode == "optimize":
            object.__setattr__(self, "optimize", True)
            object.__setattr__(self, "mode", "optimize")
        if not (np.isfinite(self.speed_mps) and self.speed_mps > 0):
            raise InvalidOptionError(f"speed must be positive and finite, got {self.speed_mps}")
        margin = self.limit_margin
        if isinstance(margin, bool) or not (isinstance(margin, int | float)
                                            and np.isfinite(margin) and 0 < margin <= 1):
            raise InvalidOptionError(f"limit_margin must be in (0, 1], got {margin!r}")
        if self.alpha is not None and self.lap_time_s is not None:
            raise InvalidOptionError("give alpha or lap_time_s, not both")
        if (self.alpha is not None or self.lap_time_s is not None) and not self.optimize:
            raise InvalidOptionError("alpha and lap_time_s need optimize=True")
        self.race_options()  # checks pieces and passage

    def race_options(self) -> RaceOptions:
        """The race line's settings."""
        return RaceOptions(pieces=self.pieces, limit_margin=self.limit_margin,
                           passage=cast(Literal["set", "centre"], self.passage))


@dataclass(frozen=True, eq=False)
class PlanResult:
    """Everything one planning run produced.

    Attributes:
        trajectory: The final trajectory, yaw included.
        solution: The final fixed-time solve (cost, method, solver details).
        timing: The optimisation's record (None for constant speed).
        feasibility: The check against the vehicle's limits (None without limits).
        stretch: Factor by which the timing was stretched for feasibility (1.0: none).
        limits_timing: The ``"limits"`` mode's record (None for the other modes).
        race: The ``"race"`` mode's optimisation record (None for the other modes).
        min_gate_speed_mps: The gate speed bound the trajectory was planned with (above the
            options' where a first plan only touched a gate's plane, see
            :data:`PASS_RETRY_SPEEDS_MPS`).
    """

    trajectory: Trajectory
    solution: Solution
    timing: TimingResult | None
    feasibility: FeasibilityReport | None
    stretch: float
    limits_timing: LimitsTimingResult | None = None
    race: RaceLine | None = None
    min_gate_speed_mps: float | None = None

    @property
    def durations_s(self) -> FloatArray:
        """Segment durations, shape (S,) (a repaired segment's pieces summed)."""
        return self.trajectory.segment_durations_s


def choose_durations(planner: MinSnapPlanner, track: Track, timing: TimingSpec
                     ) -> tuple[FloatArray, TimingResult | None]:
    """Segment durations by ``timing`` (constant speed, alpha, lap time or mean speed)."""
    if not timing.optimize:
        return constant_speed_durations(track, timing.speed_mps, planner.options.hover), None
    if timing.lap_time_s is not None and planner.options.hover:
        # The lap is timed at the last passage; the braking segment after it is the
        # optimiser's too, so its total is the lap plus that segment (a fixed point: two or
        # three rounds).
        racing = segment_count(track, hover=False)  # the segments the lap is made of
        lap = timing.lap_time_s
        if not racing * MIN_DURATION_S <= lap <= racing * MAX_DURATION_S:
            raise InvalidOptionError(
                f"lap time {lap:g} s is outside what {racing} segments of "
                f"{MIN_DURATION_S:g}-{MAX_DURATION_S:g} s can take (the lap ends at the last "
                "passage; the braking to a hover after it is not in it)")
        brake = float(constant_speed_durations(track, timing.speed_mps, True)[-1])
        res = optimize_durations(planner, track, lap_time_s=timing.lap_time_s + brake)
        iterations = res.iterations
        for _ in range(12):
            new = float(res.durations_s[-1])
            if abs(new - brake) <= 1e-8 * timing.lap_time_s:
                break
            brake = new
            res = optimize_durations(planner, track, lap_time_s=timing.lap_time_s + brake,
                                     initial_s=res.durations_s)
            iterations += res.iterations
        return res.durations_s, replace(res, iterations=iterations)
    if timing.alpha is not None or timing.lap_time_s is not None:
        res = optimize_durations(planner, track, alpha=timing.alpha, lap_time_s=timing.lap_time_s)
        return res.durations_s, res
    # Target mean speed: lap time = path length / speed; the path length depends on the
    # timing, so iterate (it settles to < 0.1 % in two or three rounds).
    lap = float(segment_lengths(track, planner.options.hover).sum()) / timing.speed_mps
    res = optimize_durations(planner, track, lap_time_s=lap)
    iterations = res.iterations
    for _ in range(4):
        length = arc_length_m(planner.solve(track, res.durations_s, yaw=False).trajectory)
        new_lap = length / timing.speed_mps
        if abs(new_lap / lap - 1.0) < 1e-3:
            break
        lap = new_lap
        res = optimize_durations(planner, track, lap_time_s=lap, initial_s=res.durations_s)
        iterations += res.iterations
    return res.durations_s, replace(res, iterations=iterations)


def plan_trajectory(track: Track, options: PlannerOptions | None = None,
                    timing: TimingSpec | None = None, *, limits: VehicleLimits | None = None,
                    make_feasible: bool = False, planner: MinSnapPlanner | None = None,
                    clearance: ClearanceConfig | None = None, repair: bool = True,
                    progress: Progress | None = None, status: Status | None = None
                    ) -> PlanResult:
    """Plan the minimum-derivative trajectory through ``track``.

    A track without a start pose is planned from its
    :func:`~trackdesigner.core.track.model.effective_start`: at rest a short way before the
    first gate (the simulator starts there too, so the referee sees the first passage). With
    the planner option ``hover`` the trajectory ends at rest at
    :func:`~.minsnap.hover_point`, a braking segment after the last passage.

    Args:
        track: The course.
        options: Planner options (degree, derivative, continuity, opening, yaw).
        timing: How durations are chosen (default: constant 8 m/s; the package-level
            ``trackdesigner.plan_trajectory`` defaults to ``trackdesigner solve``'s timing,
            within the racer's limits).
        limits: Vehicle limits to check the result against (and, for the ``"limits"`` timing,
            to plan to; that mode refuses to run without them).
        make_feasible: Stretch the timing uniformly until ``limits`` are met.
        planner: A planner to reuse (keeps its warm-started workspaces); its options win
            (where the track's sphere waypoints make them degenerate, its
            :meth:`~.minsnap.MinSnapPlanner.for_track` planner's).
        clearance: The drone's radius and margin for the geometric check (ground, arena,
            gate frames, obstacles) that joins the limits check (default
            :class:`~.clearance.ClearanceConfig`): ``feasible`` means flyable AND within the
            limits.
        progress: The race line's progress callback (see :data:`~.race.Progress`; other
            modes do not call it).
        status: Told what the planning does at every round of its longer steps (the
            within-limits timing, the path's repair, the retries; :data:`~.timing.Status`),
            in every mode (the race line's own rounds go to ``progress``).
    """
    if not isinstance(track, Track):
        raise TypeError(f"plan_trajectory: track must be a Track, got {type(track).__name__} "
                        f"(read a file with trackdesigner.load_track, or call "
                        f"trackdesigner.plan_trajectory, which takes a path)")
    if planner is None:
        planner = MinSnapPlanner(options)
    elif options is not None and options != planner.options:
        raise InvalidOptionError("options differ from the given planner's options")
    timing = timing or TimingSpec()
    track = with_effective_start(track)
    planner = planner.for_track(track)  # sphere waypoints: a well-posed cost (jerk)
    if make_feasible and limits is None:
        raise InvalidOptionError("make_feasible needs vehicle limits")
    clearance = clearance if clearance is not None else ClearanceConfig()
    if timing.mode == "race":
        return _plan_race(track, planner, timing, limits, clearance, repair, progress, status)
    first = _plan_fixed_path(track, planner, timing, limits, make_feasible, clearance, repair,
                             status)
    speed = planner.options.min_gate_speed_mps
    need = clearance.required_m
    best, best_speed = first, speed
    best_depth = float(passage_depths_m(track, first.trajectory).min(initial=np.inf))
    first_flyable = first.feasibility is None or bool(first.feasibility.flyable)
    for retry in PASS_RETRY_SPEEDS_MPS:
        if best_depth >= need or retry <= speed:
            continue
        retry_planner = MinSnapPlanner(replace(planner.options, min_gate_speed_mps=retry))
        if status is not None:
            status(f"planning again for a deeper pass: gate speed {retry:g} m/s")
        again = _plan_fixed_path(track, retry_planner.for_track(track), timing, limits,
                                 make_feasible, clearance, repair, status)
        if first_flyable and not (again.feasibility is not None
                                  and again.feasibility.flyable):
            break  # faster through the gates only hits more: stop here
        depth = float(passage_depths_m(track, again.trajectory).min(initial=np.inf))
        if depth > best_depth:
            best, best_speed, best_depth = again, retry, depth
    return replace(best, min_gate_speed_mps=best_speed)


def _plan_fixed_path(track: Track, planner: MinSnapPlanner, timing: TimingSpec,
                     limits: VehicleLimits | None, make_feasible: bool,
                     clearance: ClearanceConfig, repair: bool, status: Status | None = None
                     ) -> PlanResult:
    """:func:`plan_trajectory` for every mode but the race line, with one planner."""
    solver = RepairingPlanner(planner, track, clearance) if repair else planner
    limits_result = None
    # Timing and repair alternate: the durations are chosen with the rows and pieces found
    # so far held fixed (frozen), then the path at those durations is repaired; again while
    # the repair had to add something (a repaired path needs its own timing).
    repairing = solver if isinstance(solver, RepairingPlanner) else None
    for round_ in range(REPAIR_TIMING_ROUNDS + 1 if repairing is not None else 1):
        if repairing is not None:
            repairing.frozen = True
        if timing.mode == "limits":
            if limits is None:
                raise InvalidOptionError("the timing mode 'limits' (within the vehicle's "
                                         "limits) needs the vehicle's limits")
            limits_result = within_limits_durations(solver, track, limits,
                                                    margin=timing.limit_margin,
                                                    status=_in_round(status, round_))
            T, timing_result = limits_result.durations_s, None
        elif timing.optimize:  # the optimiser differentiates the plain QP; repaired after
            T, timing_result = choose_durations(planner, track, timing)
        else:
            T, timing_result = choose_durations(solver, track, timing)
        if repairing is None or round_ == REPAIR_TIMING_ROUNDS:
            sol = solver.solve(track, T)  # (frozen: the timing's own rows and pieces)
            break
        repairing.frozen = False
        before = repairing.state()
        if status is not None:
            status(f"repairing the path (round {round_ + 1})")
        sol = solver.solve(track, T)
        last = repairing.last
        if (last is None or last.rounds == 1 or timing.optimize
                or repairing.state() == before):
            break  # clean without new rows, nothing new to time (or a fixed optimum): done
    if repairing is not None:
        repairing.frozen = False
    if status is not None and limits is not None:
        status("checking the trajectory against the limits")
    report = (check_feasibility(sol.trajectory, limits, track=track, clearance=clearance)
              if limits is not None else None)
    stretch = 1.0
    if make_feasible and report is not None and limits is not None:
        for k in range(MAX_STRETCH_ROUNDS):
            if report.within_limits:  # slowing down does not move a path off a frame
                break
            if status is not None:
                status(f"stretching the timing into the limits (round {k + 1})")
            lam = stretch_factor_estimate(report)
            stretch *= lam
            sol = solver.solve(track, T * stretch)
            report = check_feasibility(sol.trajectory, limits, track=track,
                                       clearance=clearance)
    return PlanResult(sol.trajectory, sol, timing_result, report, stretch, limits_result)


DEPTH_FALLBACK_EXCESS = 0.5
"""A race line left this far beyond a limit (normalised excess) with the gate-depth rules is
planned again without them."""


def _plan_race(track: Track, planner: MinSnapPlanner, timing: TimingSpec,
               limits: VehicleLimits | None, clearance: ClearanceConfig, repair: bool,
               progress: Progress | None, status: Status | None = None) -> PlanResult:
    """The race line: warm-started from the within-limits plan at the same margin (its path
    clears the bodies, so the optimisation starts on the right side of every obstacle; a
    one-piece preview without obstacles from straight lines only),
    yawed by the planner's yaw option, certified by the continuous-time check and, where a
    limit is still exceeded, slowed down uniformly (a time scaling: the path stays put)."""
    if limits is None:
        raise InvalidOptionError("the timing mode 'race' (the race line) needs the vehicle's "
                                 "limits")
    # The one-piece preview of a track without obstacles starts from straight lines alone
    # (the within-limits plan would be most of its time); otherwise that plan is the start.
    # (Without the plans a shallow pass would ask for, PASS_RETRY_SPEEDS_MPS: the race
    # line crosses every gate by its own constraints, and on lsy 2025/26 the faster first
    # plan starts it better: 3.12 s against 5.26 s.)
    preview = timing.pieces == 1 and not track.obstacles
    if status is not None and not preview:
        status("race line: its start, the within-limits plan")
    warm = None if preview else _plan_fixed_path(
        track, planner, replace(timing, mode="limits"), limits, False, clearance,
        repair, _prefixed(status, "race line's start: ")).trajectory
    hover = hover_point(track) if planner.options.hover else None
    options = timing.race_options()
    line = optimise_race_line(track, limits, clearance, options,
                              hover_point=hover, initial=warm, progress=progress)
    if options.gate_depth and line.max_excess > DEPTH_FALLBACK_EXCESS and not line.cancelled:
        # The gate-depth rules left the optimisation stuck far outside the limits (a start
        # that passes the gates the other way round; a perturbed lsy 2025/26 course with the
        # gates' centres ended at a 50 s lap): planned without them, the record says so.
        if status is not None:
            status("race line: again without the gate-depth rules")
        options = replace(options, gate_depth=False)
        again = optimise_race_line(track, limits, clearance, options,
                                   hover_point=hover, initial=warm, progress=progress)
        if again.max_excess < line.max_excess:
            line = again
    yaw = planner.options.yaw
    traj = with_yaw(line.trajectory, yaw, track)
    report = check_feasibility(traj, limits, track=track, clearance=clearance)
    contact = _deepest_contact(report)
    if contact is not None and contact <= RACE_RETRY_DEPTH_M and not line.cancelled:
        # A penalty left a contact of millimetres the touch-ups did not clear: once more,
        # from this line, planned with the margin widened by twice that (the check keeps
        # the user's margin).
        wider = replace(clearance, margin_m=clearance.margin_m + max(2.0 * contact, 0.01))
        again = optimise_race_line(track, limits, wider, options,
                                   hover_point=hover, initial=line.trajectory,
                                   progress=progress)
        retraj = with_yaw(again.trajectory, yaw, track)
        rereport = check_feasibility(retraj, limits, track=track, clearance=clearance)
        if not again.cancelled and _deepest_contact(rereport) is None:
            line, traj, report = again, retraj, rereport
    if yaw == "forward" and any(v.kind is ViolationKind.YAW_RATE for v in report.violations):
        # Facing the velocity turns faster than the vehicle can yaw on this line: the yaw is
        # free (a flat output the path does not depend on), so hold it instead of slowing
        # the whole line down for the heading.
        yaw = "zero"
        traj = with_yaw(line.trajectory, yaw, track)
        report = check_feasibility(traj, limits, track=track, clearance=clearance)
    # Where a limit is still exceeded the line is slowed down uniformly (the path stays put).
    # Under a tilt limit it is held to the tilt it was planned to, not only to the limit:
    # penalty rounds that run out of iterations can leave it above (lsy summer 2025's
    # cf21B_500 line: 35 deg against 32, above the inner loop's 34 deg setpoint bound; our
    # flight fell behind and hit gate 3's frame).
    held, own = limits, report
    if limits.tilt_limited:
        margins = line.margins if line.margins is not None else options.margins(limits)
        bound = margins.planned_tilt_rad(limits.max_tilt_rad, options.limit_margin)
        held = replace(limits, max_tilt_rad=min(limits.max_tilt_rad,
                                                bound + PLANNED_TILT_TOLERANCE_RAD))
        report = check_feasibility(traj, held, track=track, clearance=clearance)
    stretch = 1.0
    for _ in range(MAX_STRETCH_ROUNDS):
        if report.within_limits:
            break
        stretch *= stretch_factor_estimate(report)
        traj = with_yaw(time_scaled(line.trajectory, stretch), yaw, track)
        report = check_feasibility(traj, held, track=track, clearance=clearance)
    if held is not limits:  # the record's report is against the vehicle's own limits
        report = own if stretch == 1.0 else check_feasibility(traj, limits, track=track,
                                                              clearance=clearance)
    sol = Solution(traj, traj.cost, "race", np.zeros((0, 0, 3)), np.zeros(0),
                   np.zeros(0, dtype=int))
    # the final line (stretched as flown) against the margins it was planned with
    line = replace(line, certificate=certify_margins(traj, track, limits, clearance,
                                                     margins=line.margins))
    return PlanResult(traj, sol, None, report, stretch, None, line)


def _in_round(status: Status | None, round_: int) -> Status | None:
    """``status`` naming the timing-repair round after the first."""
    return status if round_ == 0 else _prefixed(status, f"repair round {round_ + 1}: ")


def _prefixed(status: Status | None, prefix: str) -> Status | None:
    """``status`` with every message prefixed."""
    if status is None:
        return None
    outer = status
    return lambda message: outer(prefix + message)


def _deepest_contact(report: FeasibilityReport) -> float | None:
    """The deepest geometric violation in ``report`` (m beyond the clearance), None if
    clear."""
    depths = [v.limit - v.worst_value for v in report.violations if v.kind.is_geometric]
    return max(depths) if depths else None


def time_scaled(traj: Trajectory, factor: float) -> Trajectory:
    """``traj`` flown ``factor`` times slower along the same path: ``p'(t) = p(t / factor)``
    (durations times ``factor``, the power-``l`` coefficients over ``factor**l``)."""
    scale = factor ** -np.arange(traj.degree + 1)
    return Trajectory(traj.durations_s * factor, traj.coefficients * scale,
                      traj.gate_times_s * factor, traj.yaw_coefficients * scale,
                      traj.cost * factor**-7, traj.pieces)  # the snap integral scales so


def with_yaw(traj: Trajectory, yaw: str, track: Track) -> Trajectory:
    """``traj`` with its heading set by the planner's yaw option: ``"forward"`` faces the
    horizontal velocity (from the start's yaw where it vanishes), ``"zero"`` holds 0."""
    if yaw != "forward":
        return Trajectory(traj.durations_s, traj.coefficients, traj.gate_times_s,
                          cost=traj.cost, pieces=traj.pieces)
    T = traj.durations_s
    coef_tau = np.swapaxes(traj.coefficients, 1, 2) * (T[:, None] ** np.arange(
        traj.degree + 1))[:, :, None]
    yaw0 = track.start.yaw_rad if track.start is not None else None
    return Trajectory(T, traj.coefficients, traj.gate_times_s,
                      forward_yaw_coefficients(coef_tau, T, yaw0), traj.cost, traj.pieces)
