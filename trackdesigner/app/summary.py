"""The summary of a planning run: the ``solve --json`` object (the REST API returns the same);
and a flight's crash reasons and outcomes in words for the human printouts (the JSON outputs
keep the raw names: ``gate_frame``, ``out_of_bounds``, ...)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from trackdesigner.core.planning.feasibility import Violation
from trackdesigner.core.planning.margins import margins_record
from trackdesigner.core.planning.pipeline import PlanResult
from trackdesigner.core.planning.race import RaceLine
from trackdesigner.core.planning.trajectory import (
    ACCELERATION,
    POSITION,
    VELOCITY,
    Trajectory,
    arc_length_m,
)
from trackdesigner.core.track.checks import gate_label, ground_warnings, obstacle_warnings
from trackdesigner.core.track.model import Track

if TYPE_CHECKING:
    from trackdesigner.app.flight import Plan

SUMMARY_DT_S = 0.002
MAX_SUMMARY_SAMPLES = 200_000  # long trajectories are sampled more coarsely, not without bound
CRASH_WORDS = {"gate_frame": "hit a gate's frame", "ground": "hit the ground",
               "obstacle": "hit an obstacle", "out_of_bounds": "left the track's bounds"}
OUTCOME_WORDS = {"finished": "finished", "crashed": "crashed", "missed_gate": "missed a gate",
                 "time_limit": "ran out of time", "plan_failed": "could not be planned"}


def crash_words(reason: str | None, detail: str | None = None) -> str:
    """What happened, in words, from a flight's ``crash_reason`` and ``crash_detail`` (the
    referee's phrase): "hit the frame of G4", "hit pole 2", "hit the ground", "left the
    arena's bounds"; without a detail, the reason's words ("hit a gate's frame"); "crashed"
    for no or an unknown reason."""
    if detail:
        return f"left {detail}" if reason == "out_of_bounds" else f"hit {detail}"
    return CRASH_WORDS.get(reason or "", "crashed")


def failure_words(key: str) -> str:
    """A sweep's ``crash_reasons`` key in words: a crash reason (:func:`crash_words`) or an
    outcome other than finishing ("missed a gate", "ran out of time", "could not be
    planned"); an unknown key as it is."""
    if key in CRASH_WORDS:
        return CRASH_WORDS[key]
    return OUTCOME_WORDS.get(key, "crashed (no reason recorded)" if key == "unknown" else key)



def lap_time_s(traj: Trajectory) -> float:
    """The time of the last passage (what a race times); the trajectory's braking to a hover
    after it is not in the lap (``flight_time_s`` has it)."""
    return float(traj.gate_times_s[-1]) if traj.gate_times_s.size else traj.duration_s


def unflyable_message(result: PlanResult | Plan, track: Track | None = None) -> str | None:
    """Why the plan is refused, naming the first broken rule, its gate or obstacle and its
    segment, and what to try (:func:`contact_advice`; with ``track``, the flown one, naming
    the gates there); None when the path keeps the clearance (or was not checked)."""
    rep = result.feasibility
    if rep is None or rep.flyable:
        return None
    contacts = [v for v in rep.violations if v.kind.is_geometric]
    first, others = contacts[0], len(contacts) - 1
    more = f" (and {others} more)" if others > 0 else ""
    hint = contact_advice(first, track, result.trajectory)
    return (f"the planned path is not flyable, even repaired: it {first.describe()}{more}; "
            f"{hint}")


ARENA_FACES = {(2, True): "ceiling", (2, False): "floor"}
_CONTACT_SAMPLES = 64  # over a contact's interval, to find the arena face it crosses


def gates_around(track: Track, traj: Trajectory, t0_s: float, t1_s: float) -> list[str]:
    """The gates (:func:`~trackdesigner.core.track.checks.gate_label`) passed between times
    ``t0_s`` and ``t1_s`` of ``traj``, else those of the passages just before and after."""
    times = np.asarray(traj.gate_times_s, dtype=float)
    passages = track.passages
    if times.size != len(passages) or not passages:
        return []
    inside = np.flatnonzero((times >= t0_s) & (times <= t1_s))
    if inside.size:
        idx = [int(p) for p in inside]
    else:
        after = int(np.searchsorted(times, 0.5 * (t0_s + t1_s)))
        idx = [p for p in (after - 1, after) if 0 <= p < len(passages)]
    return [gate_label(track, i) for i in dict.fromkeys(passages[p] for p in idx)]


def arena_face(track: Track, traj: Trajectory, v: Violation) -> tuple[int, bool, float] | None:
    """``(axis, upper, bound)`` of the arena face the contact ``v`` comes nearest or crosses
    (sampled over its interval), None without an arena."""
    arena = track.arena
    if arena is None:
        return None
    t = np.linspace(v.t_start_s, v.t_end_s, _CONTACT_SAMPLES)
    pos = np.asarray(traj.evaluate(np.clip(t, 0.0, traj.duration_s), POSITION)).reshape(-1, 3)
    lo, hi = np.array(arena.lower), np.array(arena.upper)
    margins = np.concatenate([pos - lo, hi - pos], axis=1)  # (M, 6): lower x,y,z, upper x,y,z
    face = int(np.unravel_index(np.argmin(margins), margins.shape)[1])
    axis, upper = face % 3, face >= 3
    return axis, upper, float(hi[axis] if upper else lo[axis])


def contact_advice(v: Violation, track: Track | None, traj: Trajectory) -> str:
    """What to try against the contact ``v``, in the right direction and naming the gates
    there when ``track`` is given: for the ground "raise G3 and G4", for the arena's ceiling
    "lower G3 and G4 or raise the arena's ceiling (arena.upper[2] = 2.50 m)", for a wall "move
    ... away from the arena's wall at x = 10.00 m", and so on."""
    kind = v.kind.value
    if kind in ("gate_frame", "obstacle"):
        return ("move the gates apart or turn the one before it, move the obstacle, or pass "
                "--within-opening")
    names = gates_around(track, traj, v.t_start_s, v.t_end_s) if track else []
    gates = " and ".join(names) if names else "the gates there"
    if kind == "ground":
        return f"raise {gates}, or fly slower through the dip"
    face = arena_face(track, traj, v) if track is not None else None
    if face is None:
        return f"move {gates} away from the arena's boundary, or fly slower there"
    axis, upper, bound = face
    key = f"arena.{'upper' if upper else 'lower'}[{axis}]"
    if axis == 2 and upper:
        return (f"lower {gates} or raise the arena's ceiling ({key} = {bound:.2f} m), or fly "
                f"slower there")
    if axis == 2:
        return (f"raise {gates} or lower the arena's floor ({key} = {bound:.2f} m), or fly "
                f"slower there")
    return (f"move {gates} away from the arena's wall at {'xyz'[axis]} = {bound:.2f} m ({key}) "
            f"or move the wall out, or fly slower there")


def track_warnings(track: Track) -> list[str]:
    """What is odd about ``track`` though it is valid, in words (a gate's frame reaching into
    the ground, an obstacle reaching into an opening:
    :func:`~trackdesigner.core.track.checks.ground_warnings`, :func:`~.checks.obstacle_warnings`);
    empty if nothing."""
    return [*ground_warnings(track), *obstacle_warnings(track)]


def flight_warnings(metrics: Mapping[str, Any]) -> list[str]:
    """What went beyond the vehicle's declared limits in a flight, in words (its tilt past
    the tilt limit, ``tilt_limit_exceeded``); empty if nothing."""
    if not metrics.get("tilt_limit_exceeded"):
        return []
    when = metrics.get("max_tilt_time_s")
    at = f" at t = {when:.2f} s" if when is not None else ""
    return [f"the flight tilted to {metrics['max_tilt_deg']:.1f} deg{at}, beyond the "
            f"vehicle's {metrics['tilt_limit_deg']:g} deg tilt limit"]


def flight_summary(metrics: Mapping[str, Any], track: Track) -> dict[str, Any]:
    """The ``simulate --json`` object: a flight's ``metrics`` and the ``warnings`` of the
    ``track`` flown (:func:`track_warnings`) and of the flight (:func:`flight_warnings`)."""
    return {**metrics, "warnings": [*track_warnings(track), *flight_warnings(metrics)]}


def plan_summary(track: Track, result: PlanResult, solve_ms: float) -> dict[str, Any]:
    """``track, segments, lap_time_s, max_speed_mps, max_accel_mps2, solve_ms, feasible,
    violations, warnings`` and more; maxima sampled every ``SUMMARY_DT_S`` (at most
    ``MAX_SUMMARY_SAMPLES`` samples), the maximum speed also from the feasibility check's
    exact extrema; ``warnings`` are the track's (:func:`track_warnings`)."""
    traj = result.trajectory
    n = min(MAX_SUMMARY_SAMPLES, max(2, int(traj.duration_s / SUMMARY_DT_S) + 1))
    derivs = traj.evaluate_up_to(np.linspace(0.0, traj.duration_s, n), ACCELERATION)
    speed = float(np.linalg.norm(derivs[VELOCITY], axis=-1).max())
    accel = float(np.linalg.norm(derivs[ACCELERATION], axis=-1).max())
    length = arc_length_m(traj)
    rep = result.feasibility
    out: dict[str, Any] = {
        "track": track.name,
        "segments": traj.segment_durations_s.size,
        "pieces": traj.n_segments,
        "lap_time_s": lap_time_s(traj),
        "flight_time_s": traj.duration_s,
        "max_speed_mps": max(speed, rep.max_speed_mps if rep else 0.0),
        "max_accel_mps2": accel,
        "solve_ms": solve_ms,
        "feasible": bool(rep.feasible) if rep else None,
        "flyable": bool(rep.flyable) if rep else None,
        "violations": [v.to_dict() for v in rep.violations] if rep else [],
        "gates": len(track.gates),
        "passages": len(track.passages),
        "path_length_m": length,
        "mean_speed_mps": length / traj.duration_s,
        "cost": result.solution.cost,
        "method": result.solution.method,
        "stretch": result.stretch,
        "start_position": [float(x) for x in traj.evaluate(0.0, POSITION)],
        "warnings": track_warnings(track),
    }
    if result.timing is not None:
        out["timing"] = {"iterations": result.timing.iterations,
                         "converged": result.timing.converged, "reason": result.timing.reason,
                         "alpha": result.timing.alpha}
    if result.limits_timing is not None:
        out["within_limits"] = result.limits_timing.to_dict()
    if result.race is not None:
        out["race"] = race_summary(result.race, result.trajectory)
    return out


def race_summary(line: RaceLine, traj: Trajectory) -> dict[str, Any]:
    """The race line's record: its optimisation, the pieces per segment and the margins
    (``"margins"``: every margin planned with, units in the keys, and what the line reached:
    per passage the depth past / before the gate's plane, the backward passes, the largest
    tilt, jerk and thrust; see :func:`~trackdesigner.core.planning.margins.margins_record`)."""
    return {"pieces_per_segment": int(traj.pieces[0]) if traj.pieces else 1,
            "iterations": line.iterations, "evaluations": line.evaluations,
            "rounds": line.rounds, "touch_ups": line.touch_ups,
            "max_excess": line.max_excess, "cancelled": line.cancelled,
            "rotor_peak_fraction": _finite_or_none(line.rotor_peak_fraction),
            "rotor_floor_fraction": _finite_or_none(line.rotor_floor_fraction),
            "margins": margins_record(line.margins, line.certificate)}


def _finite_or_none(x: float) -> float | None:
    """``x``, or None where it is NaN (JSON has no NaN)."""
    return None if math.isnan(x) else float(x)
