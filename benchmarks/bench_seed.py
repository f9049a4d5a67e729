"""Seed benchmark: our planner's fast path against the seed paper's own QP formulation.

Usage: ``python benchmarks/bench_seed.py [--quick] [--json]``.

Compared, side by side in one process (each case's repeats back to back, as ``solve --repeat``
runs them; ``time.perf_counter`` around each call; warm-up calls excluded; medians; one BLAS
thread; the process pinned to CPU 0 where ``os.sched_setaffinity`` exists), on a 19-gate closed
Lissajous track (gates ~10 m apart, ``bench_planner.lissajous_track``) from its effective start
(at rest before gate 1), with constant-speed (8 m/s) durations:

a. the seed's formulation as its section IV-A writes it (eq. 4-12), built and solved cold each
   call (:func:`seed_solve`): the power-basis coefficients of every segment and axis as the
   variables (degree 5: 6 x 3 per segment), the block-diagonal snap cost, every constraint a
   dense row, every equality a pair of inequalities, solved by a new OSQP solver;
b. ours as ``trackdesigner solve --speed 8 --repeat 30`` times each repeat: a new
   ``MinSnapPlanner(PlannerOptions(yaw="zero"))`` and ``plan_trajectory`` (timing, QP and the
   clearance check with its repair, with the CLI's clearance for the racer; the track is
   clear, so no repair: the QP with its yaw and the check);
c. for information, the same with ``repair=False`` (the bare QP path of the pipeline), a bare
   cold ``MinSnapPlanner.solve(track, T, yaw=False)``, and b. again with every repeat right
   after a seed solve (interleaved: the seed's large arrays leave the caches and the heap
   cold, and b. takes about half as long again).

Both solve the same QP (minimum snap, degree 5, continuity up to acceleration, start at rest,
gate positions at the centres, gate velocities along the gate axes with a free speed >= 0.1 m/s);
the run asserts that the seed's solution passes every gate centre within 1e-3 m and that its
cost is within a few percent of ours, and reports how far the two solutions are apart.

Goal (issue 12): the plain fast path keeps its speed, b. at least 30x faster than a.

``--quick`` runs 5 repeats (a smoke test; its timings mean little). ``--json`` prints one JSON
object instead of the table.
"""

from __future__ import annotations

import gc
import json
import platform
import sys
import time
from collections.abc import Callable
from math import factorial
from typing import Any

import numpy as np
import osqp
import scipy
import scipy.sparse as sp
from bench_planner import lissajous_track  # benchmarks/bench_planner.py
from common import start  # benchmarks/common.py

from trackdesigner.app.flight import clearance_for
from trackdesigner.core.geometry.polynomial import power_cost_matrix
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.planning.clearance import ClearanceConfig
from trackdesigner.core.planning.minsnap import MinSnapPlanner, PlannerOptions
from trackdesigner.core.planning.pipeline import PlanResult, TimingSpec, plan_trajectory
from trackdesigner.core.planning.timing import constant_speed_durations
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.track.model import Track, with_effective_start
from trackdesigner.core.vehicle.params import get_vehicle

N_GATES = 19
SPEED_MPS = 8.0
REPEATS, QUICK_REPEATS = 30, 5
WARMUP, QUICK_WARMUP = 2, 1
GOAL_RATIO = 30.0

DEGREE = 5  # the paper's quintics (eq. 1)
SNAP = 4  # the derivative whose squared integral is minimised (eq. 2)
CONTINUITY = 2  # continuous up to acceleration at the junctions (eq. 10)
MIN_GATE_SPEED_MPS = 0.1  # the "positive dot product" row of IV-A.4, as PlannerOptions'
NC = DEGREE + 1  # coefficients per segment and axis

GATE_TOL_M = 1e-3
COST_REL_TOL = 0.03  # "within a few percent"


# --- the seed's formulation ---------------------------------------------------------------

def c_row(t: float, order: int) -> FloatArray:
    """The paper's ``c(t, o)`` (eq. 8): ``d^o/dt^o`` of ``[1, t, ..., t^5]`` at local time
    ``t`` (seconds), the element-wise product of ``c_t(t, o)`` and ``c_d(o)``."""
    row = np.zeros(NC)
    for j in range(order, NC):
        row[j] = factorial(j) / factorial(j - order) * t ** (j - order)
    return row


def segment_cost(duration_s: float) -> FloatArray:
    """``Q_n`` (eq. 5-7) for real-time coefficients on ``[0, d_n]``: ``k^T Q_n k`` is the
    integral of the squared snap over the segment (the unit-interval matrix rescaled)."""
    d = np.diag(duration_s ** np.arange(NC))
    out: FloatArray = d @ power_cost_matrix(DEGREE, SNAP) @ d * duration_s ** (1 - 2 * SNAP)
    return out


def var(segment: int, axis: int) -> slice:
    """The columns of ``k_{axis, segment}``: variables ordered segment, axis, coefficient."""
    i = (3 * segment + axis) * NC
    return slice(i, i + NC)


def seed_problem(track: Track, durations_s: FloatArray) -> tuple[FloatArray, FloatArray,
                                                                  FloatArray]:
    """The seed's QP ``min 1/2 x^T H x  s.t.  L x <= b`` (eq. 4), dense: H (n, n), L (m, n),
    b (m,); every equality ``a x = v`` is the pair of rows ``a x <= v`` and ``-a x <= -v``
    (as eq. 11's text does it), the gate speed the one true inequality.

    The paper works in NED; our world frame is z-up. Nothing here depends on the frame: the
    positions, gate axes and in-plane directions are all given in the track's (z-up) world
    frame, and the QP of eq. 4-12 is the same in any right-handed frame."""
    if track.start is None:
        raise ValueError("the seed's formulation starts at rest: give a track with a start pose")
    T = np.asarray(durations_s, dtype=float)
    n_seg = T.size
    if n_seg != len(track.passages):
        raise ValueError(f"{len(track.passages)} passages from a start need as many "
                         f"durations, got {n_seg}")
    n = 3 * NC * n_seg
    H = np.zeros((n, n))
    for s in range(n_seg):
        q = segment_cost(float(T[s]))
        for a in range(3):
            H[var(s, a), var(s, a)] = q  # H = diag(Q_0, Q_1, ..., Q_N), every axis alike

    eq_rows: list[FloatArray] = []
    eq_vals: list[float] = []
    ineq_rows: list[FloatArray] = []
    ineq_vals: list[float] = []

    def equal(cols: list[tuple[slice, FloatArray]], value: float) -> None:
        r = np.zeros(n)
        for c, v in cols:
            r[c] += v
        eq_rows.append(r)
        eq_vals.append(value)

    # Start at rest: waypoint constraints (eq. 9) of order 0, 1, 2 at t = 0 of segment 0.
    p0 = np.asarray(track.start.position, dtype=float)
    for order in range(CONTINUITY + 1):
        for a in range(3):
            equal([(var(0, a), c_row(0.0, order))], float(p0[a]) if order == 0 else 0.0)
    # Passage p is the end of segment p (the start comes first): its gate's centre (eq. 9) and
    # the direction rows (eq. 12) on the velocity there: zero along n_1, n_2 (columns 1, 2 of
    # the gate -> world rotation, the gate's plane), and a speed along the axis (column 0) of
    # at least MIN_GATE_SPEED_MPS, written -axis . v <= -MIN_GATE_SPEED_MPS.
    centres = track.gate_centres[track.passage_array]
    rot = track.gate_rotations[track.passage_array]
    for p in range(n_seg):
        d = float(T[p])
        for a in range(3):
            equal([(var(p, a), c_row(d, 0))], float(centres[p, a]))
        vel = c_row(d, 1)
        for col in (1, 2):
            equal([(var(p, a), rot[p, a, col] * vel) for a in range(3)], 0.0)
        r = np.zeros(n)
        for a in range(3):
            r[var(p, a)] = -rot[p, a, 0] * vel
        ineq_rows.append(r)
        ineq_vals.append(-MIN_GATE_SPEED_MPS)
    # Continuity at every junction (eq. 10-11): x_s^(o)(d_s) - x_{s+1}^(o)(0) = 0, o = 0..2.
    for s in range(n_seg - 1):
        d = float(T[s])
        for order in range(CONTINUITY + 1):
            for a in range(3):
                equal([(var(s, a), c_row(d, order)), (var(s + 1, a), -c_row(0.0, order))], 0.0)
    E, e = np.array(eq_rows), np.array(eq_vals)
    L = np.vstack([E, -E, np.array(ineq_rows)])
    b = np.concatenate([e, -e, np.array(ineq_vals)])
    return H, L, b


def seed_solve(track: Track, durations_s: FloatArray,
               info: dict[str, Any] | None = None) -> np.ndarray:
    """The seed's trajectory through ``track`` (with a start pose) for ``durations_s`` (one
    per passage), built and solved cold: power-basis coefficients of local time in seconds,
    shape (S, 3, 6) (``Trajectory.coefficients``' layout). ``info``: filled with OSQP's
    status and iteration count."""
    H, L, b = seed_problem(track, durations_s)
    # Dense throughout; csc only because OSQP takes nothing else (P: its upper triangle).
    P = sp.csc_matrix(np.triu(H))
    A = sp.csc_matrix(L)
    solver = osqp.OSQP()
    solver.setup(P, np.zeros(H.shape[0]), A, np.full(b.size, -np.inf), b, verbose=False,
                 eps_abs=1e-6, eps_rel=1e-6, polishing=False, max_iter=200_000)
    res = solver.solve()
    if info is not None:
        info.update(status=str(res.info.status), iterations=int(res.info.iter),
                    rows=int(L.shape[0]), variables=int(L.shape[1]))
    x = np.asarray(res.x, dtype=float)
    if x.shape != (H.shape[0],) or not np.all(np.isfinite(x)):
        raise RuntimeError(f"OSQP failed on the seed's QP: {res.info.status}")
    return x.reshape(-1, 3, NC)


def seed_cost(coefficients: np.ndarray, durations_s: FloatArray) -> float:
    """``x^T H x``: the integral of the squared snap over all segments and axes."""
    return float(sum(c @ segment_cost(float(d)) @ c
                     for seg, d in zip(coefficients, durations_s, strict=True) for c in seg))


# --- ours ------------------------------------------------------------------------------------

OPTIONS = PlannerOptions(yaw="zero")
TIMING = TimingSpec(speed_mps=SPEED_MPS)


def ours_solve(track: Track, clearance: ClearanceConfig, repair: bool = True) -> PlanResult:
    """One repeat of ``trackdesigner solve --speed 8 --repeat N``: a new planner and the
    pipeline (constant-speed timing, QP, clearance check and repair unless ``repair=False``)."""
    planner = MinSnapPlanner(OPTIONS)
    return plan_trajectory(track, planner.options, TIMING, planner=planner,
                           clearance=clearance, repair=repair)


# --- the run ---------------------------------------------------------------------------------

def block_ms(fn: Callable[[], object], reps: int, warmup: int,
             before: Callable[[], object] | None = None) -> float:
    """Median wall time of ``fn()`` in milliseconds over ``reps`` calls after ``warmup``
    untimed ones; ``before``: called (untimed) ahead of every timed call."""
    for _ in range(warmup):
        fn()
    gc.collect()
    times = np.empty(reps)
    for i in range(reps):
        if before is not None:
            before()
        t0 = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - t0
    return float(np.median(times)) * 1e3


LABELS = {
    "seed": "seed: dense rows, equalities as pairs, OSQP (cold)",
    "ours": "ours: solve --speed 8 (new planner, QP + clearance)",
    "ours_no_repair": "ours: plan_trajectory(repair=False)",
    "ours_bare": "ours: MinSnapPlanner(...).solve(yaw=False) cold",
    "ours_after_seed": "ours: solve --speed 8, each right after a seed solve",
}


def run(quick: bool) -> dict[str, Any]:
    course = with_effective_start(lissajous_track(N_GATES))  # both plan this very problem
    T = constant_speed_durations(course, SPEED_MPS)
    clearance = clearance_for(get_vehicle("racer"))  # the CLI's (solve --vehicle racer)

    # Check that both solve the same problem, and how far apart their answers are.
    info: dict[str, Any] = {}
    coef = seed_solve(course, T, info)
    result = ours_solve(course, clearance)
    traj = result.trajectory
    assert np.allclose(traj.durations_s, T), "the pipeline chose other durations"
    assert result.solution.method == "banded", result.solution.method  # no repair rows
    gate_t = np.cumsum(T)
    seed_traj = Trajectory(T, coef, gate_t)
    centres = course.gate_centres[course.passage_array]
    seed_gate_err = float(np.linalg.norm(seed_traj.evaluate(gate_t) - centres, axis=1).max())
    ours_gate_err = float(np.linalg.norm(traj.evaluate(traj.gate_times_s) - centres,
                                         axis=1).max())
    assert seed_gate_err <= GATE_TOL_M, f"seed misses a gate centre by {seed_gate_err:.3g} m"
    c_seed, c_ours = seed_cost(coef, T), float(result.solution.cost)
    rel_cost = c_seed / c_ours - 1.0
    assert abs(rel_cost) <= COST_REL_TOL, f"costs differ: seed {c_seed:.6g}, ours {c_ours:.6g}"
    t = np.linspace(0.0, traj.duration_s, 4001)
    pos_diff = float(np.linalg.norm(seed_traj.evaluate(t) - traj.evaluate(t), axis=1).max())
    vel_diff = float(np.linalg.norm(seed_traj.evaluate(t, 1) - traj.evaluate(t, 1),
                                    axis=1).max())
    axes = course.gate_rotations[course.passage_array][:, :, 0]
    v_seed, v_ours = seed_traj.evaluate(gate_t, 1), traj.evaluate(traj.gate_times_s, 1)
    seed_off_axis = float(np.linalg.norm(
        v_seed - np.sum(v_seed * axes, axis=1)[:, None] * axes, axis=1).max())
    speed_diff = float(np.abs(np.sum((v_seed - v_ours) * axes, axis=1)).max())
    check = {"seed_gate_error_m": seed_gate_err, "ours_gate_error_m": ours_gate_err,
             "seed_cost": c_seed, "ours_cost": c_ours, "cost_rel_diff": rel_cost,
             "max_position_diff_m": pos_diff, "max_velocity_diff_mps": vel_diff,
             "max_gate_speed_diff_mps": speed_diff,
             "seed_off_axis_velocity_mps": seed_off_axis,
             "min_gate_speed_mps": float(np.sum(v_ours * axes, axis=1).min()),
             "osqp": info, "ours_method": result.solution.method}

    cases: dict[str, Callable[[], object]] = {
        "seed": lambda: seed_solve(course, T),
        "ours": lambda: ours_solve(course, clearance),
        "ours_no_repair": lambda: ours_solve(course, clearance, repair=False),
        "ours_bare": lambda: MinSnapPlanner(OPTIONS).solve(course, T, yaw=False),
    }
    reps = QUICK_REPEATS if quick else REPEATS
    warmup = QUICK_WARMUP if quick else WARMUP
    ms = {k: block_ms(fn, reps, warmup) for k, fn in cases.items()}
    ms["ours_after_seed"] = block_ms(cases["ours"], reps, warmup, before=cases["seed"])
    ratios = {k: ms["seed"] / ms[k] for k in ms if k != "seed"}
    return {"track": {"name": course.name, "gates": N_GATES, "segments": int(T.size),
                      "lap_time_s": float(T.sum()), "speed_mps": SPEED_MPS},
            "repeats": reps, "median_ms": ms, "ratio_seed_over": ratios,
            "goal_ratio": GOAL_RATIO, "passed": ratios["ours"] >= GOAL_RATIO, "check": check}


def main(argv: list[str] | None = None) -> int:
    args, pinned = start(__doc__, f"{QUICK_REPEATS} repeats (smoke test)", argv)
    out = run(args.quick)
    env = {"python": platform.python_version(), "numpy": np.__version__,
           "scipy": scipy.__version__, "osqp": getattr(osqp, "__version__", None),
           "pinned_cpu": 0 if pinned else None, "blas_threads": 1, "quick": args.quick}
    if args.json:
        print(json.dumps({"environment": env, **out}, indent=2))
        return 0
    tr, ms, ratios, ck = out["track"], out["median_ms"], out["ratio_seed_over"], out["check"]
    print(f"trackdesigner vs the seed's QP - medians of {out['repeats']} cold solves, python "
          f"{env['python']}, numpy {env['numpy']}, osqp {env['osqp']}, 1 BLAS thread, "
          + ("pinned to CPU 0" if pinned else "NOT pinned (no os.sched_setaffinity)")
          + (", QUICK run" if args.quick else ""))
    print(f"track {tr['name']}: {tr['gates']} gates from the effective start, {tr['segments']} "
          f"segments, {tr['speed_mps']:g} m/s constant-speed durations (lap {tr['lap_time_s']:.2f}"
          f" s)")
    width = max(len(v) for v in LABELS.values())
    print(f"{'case':<{width}} | {'median':>11} | seed / case")
    print("-" * (width + 30))
    for k, label in LABELS.items():
        ratio = "-" if k == "seed" else f"{ratios[k]:.1f}x"
        print(f"{label:<{width}} | {ms[k]:>8.3f} ms | {ratio}")
    verdict = "pass" if out["passed"] else "FAIL"
    print(f"\ngoal: seed / ours (solve --speed 8) >= {GOAL_RATIO:g}x: {ratios['ours']:.1f}x, "
          f"{verdict}")
    o = ck["osqp"]
    print(f"seed QP: {o['variables']} variables, {o['rows']} dense rows; OSQP {o['status']} "
          f"in {o['iterations']} iterations")
    print(f"same solution: cost seed {ck['seed_cost']:.6g}, ours {ck['ours_cost']:.6g} "
          f"({ck['cost_rel_diff']:+.2e} relative); gate centres missed by at most "
          f"{ck['seed_gate_error_m']:.2e} m (seed), {ck['ours_gate_error_m']:.2e} m (ours); "
          f"paths apart by at most {ck['max_position_diff_m']:.2e} m, "
          f"{ck['max_velocity_diff_mps']:.2e} m/s; gate speeds by "
          f"{ck['max_gate_speed_diff_mps']:.2e} m/s; seed's velocity off the gate axis "
          f"{ck['seed_off_axis_velocity_mps']:.2e} m/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
