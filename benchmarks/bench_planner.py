"""Planner benchmarks: medians of wall-clock times of the solves the designer depends on.

Usage: ``python benchmarks/bench_planner.py [--quick] [--json]``.

Measured (``time.perf_counter`` around each call; warm-up calls excluded; medians over many
repetitions; one BLAS thread via ``limit_blas_threads``; the process pinned to CPU 0 where
``os.sched_setaffinity`` exists):

a. the built-in 15-gate track through the gate centres with direction constraints, fixed
   constant-speed (8 m/s) durations, QP build + solve: re-solved by a kept ``MinSnapPlanner``
   and cold (a new planner each time), with ``yaw="zero"`` and, for information, ``"forward"``;
b. the within-opening variant: cold, and warm re-solves alternating between the track and
   the track with gate 5 moved 10 cm in x (durations recomputed each time);
c. time optimisation to the lap time of 8 m/s (``rel_tol`` 1e-4), and the alpha mode; the
   timing within the racer's limits (``plan_trajectory`` with ``TimingSpec(mode="limits")``,
   for information);
d. synthetic tracks of 10, 100 and 1000 gates (closed Lissajous curve, gates ~10 m apart);
e. ``Trajectory.evaluate_up_to(t, 4)`` at 10,000 times.

``--quick`` cuts the repetitions for a smoke test (its timings mean little). ``--json`` prints
one JSON object instead of the table.
"""

from __future__ import annotations

import gc
import json
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from common import start  # benchmarks/common.py

from trackdesigner.core.geometry.frames import quat_from_euler_zyx
from trackdesigner.core.planning.minsnap import MinSnapPlanner, PlannerOptions, Solution
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.planning.timing import constant_speed_durations, optimize_durations
from trackdesigner.core.track.model import Gate, Track
from trackdesigner.core.vehicle.params import get_vehicle
from trackdesigner.io.builtin import default_track

SPEED_MPS = 8.0
GATE_SPACING_M = 10.0
MOVED_GATE, MOVE_M = 5, 0.1
SCALING_SIZES = (10, 100, 1000)
N_SAMPLES = 10_000


@dataclass
class Case:
    """One row of the table."""

    key: str
    label: str
    median_ms: float
    target_ms: float | None = None
    method: str | None = None
    note: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def passed(self) -> bool | None:
        return None if self.target_ms is None else self.median_ms <= self.target_ms


def median_ms(fn: Callable[[], object], reps: int, warmup: int) -> float:
    """Median wall time of ``fn()`` in milliseconds, after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    gc.collect()
    times = np.empty(reps)
    for i in range(reps):
        t0 = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - t0
    return float(np.median(times)) * 1e3


def lissajous_track(n: int) -> Track:
    """``n`` gates ~``GATE_SPACING_M`` apart on a closed 1:1 Lissajous curve (an ellipse of
    axes ratio 0.6 in plan) with a 2:1 height wave (1.5-4.5 m), each gate facing along the
    tangent, so the optimal speeds through the gates stay positive (on a 1:2 figure-eight the
    free ends of some sizes swing backwards through the end gates). Deterministic."""
    th = np.linspace(0.0, 2.0 * np.pi, 400 * n + 1)

    def curve(radius: float) -> np.ndarray:
        return np.stack([radius * np.cos(th), 0.6 * radius * np.sin(th),
                         3.0 + 1.5 * np.sin(2.0 * th)], axis=1)

    planar = np.linalg.norm(np.diff(curve(1.0)[:, :2], axis=0), axis=1).sum()
    pts = curve(GATE_SPACING_M * n / planar)
    s = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))))
    th_g = np.interp(np.arange(n) * s[-1] / n, s, th)
    pos = np.stack([np.interp(th_g, th, pts[:, a]) for a in range(3)], axis=1)
    tan = np.stack([np.interp(th_g, th, np.gradient(pts[:, a], th)) for a in range(3)], axis=1)
    gates = []
    for p, d in zip(pos, tan, strict=True):
        yaw, pitch = np.arctan2(d[1], d[0]), -np.arctan2(d[2], np.hypot(d[0], d[1]))
        gates.append(Gate(position=tuple(p), quaternion_wxyz=tuple(quat_from_euler_zyx(
            yaw, pitch, 0.0))))
    return Track(name=f"lissajous-{n}", gates=tuple(gates), closed=True)


def moved_gate_track(track: Track) -> Track:
    g = track.gates[MOVED_GATE]
    x, y, z = g.position
    gates = list(track.gates)
    gates[MOVED_GATE] = replace(g, position=(x + MOVE_M, y, z))
    return replace(track, gates=tuple(gates))


def run(quick: bool) -> tuple[list[Case], Solution]:
    def reps(n: int) -> int:
        return max(3, n // 50) if quick else n

    def warm(n: int) -> int:
        return 2 if quick else n

    track = default_track()
    T = constant_speed_durations(track, SPEED_MPS)
    cases: list[Case] = []

    # a. exact centres, fixed durations.
    for yaw, target in (("zero", 0.3), ("forward", None)):
        opts = PlannerOptions(yaw=yaw)
        kept = MinSnapPlanner(opts)
        sol = kept.solve(track, T)
        info = "" if target else "for information; yaw post-processing included"
        cases.append(Case(f"exact_{yaw}_kept", f"15 gates, yaw={yaw}: re-solve, kept planner",
                          median_ms(lambda p=kept: p.solve(track, T), reps(1000), warm(50)),
                          target, sol.method, info))
        cases.append(Case(f"exact_{yaw}_cold", f"15 gates, yaw={yaw}: cold, new planner",
                          median_ms(lambda o=opts: MinSnapPlanner(o).solve(track, T),
                                    reps(1000), warm(50)), target, sol.method, info))
    base_sol = MinSnapPlanner(PlannerOptions(yaw="zero")).solve(track, T)

    # b. within the opening (inequality-constrained).
    wo = PlannerOptions(within_opening=True, yaw="zero")
    method = MinSnapPlanner(wo).solve(track, T).method
    cases.append(Case("opening_cold", "15 gates, within opening: cold, new planner",
                      median_ms(lambda: MinSnapPlanner(wo).solve(track, T), reps(300), warm(20)),
                      3.0, method))
    moved, planner = moved_gate_track(track), MinSnapPlanner(wo)
    pair, flip = (track, moved), [0]

    def drag() -> Solution:
        flip[0] ^= 1
        tr = pair[flip[0]]
        return planner.solve(tr, constant_speed_durations(tr, SPEED_MPS))

    iters = [drag().solver_iterations for _ in range(4)]
    cases.append(Case("opening_warm", f"15 gates, within opening: warm, gate {MOVED_GATE} "
                      f"+{MOVE_M:g} m x", median_ms(drag, reps(1000), warm(50)), 0.5,
                      drag().method, "active bounds kept and verified by the KKT conditions; "
                      f"OSQP iterations per re-solve {min(iters)}-{max(iters)}",
                      {"osqp_iterations": max(iters)}))

    # c. time optimisation (kept planner, as the designer holds one).
    lap = float(T.sum())
    opt_planner = MinSnapPlanner(PlannerOptions(yaw="zero"))
    res = optimize_durations(opt_planner, track, lap_time_s=lap)
    cases.append(Case("timeopt_lap", f"15 gates, optimise durations, lap {lap:.2f} s",
                      median_ms(lambda: optimize_durations(opt_planner, track, lap_time_s=lap),
                                reps(200), warm(5)), 10.0, None,
                      f"{res.iterations} Newton iterations, converged={res.converged}",
                      {"iterations": res.iterations, "converged": res.converged}))
    res_a = optimize_durations(opt_planner, track, alpha=res.alpha)
    cases.append(Case("timeopt_alpha", f"15 gates, optimise durations, alpha={res.alpha:.3g}",
                      median_ms(lambda: optimize_durations(opt_planner, track, alpha=res.alpha),
                                reps(200), warm(5)), None, None,
                      f"{res_a.iterations} iterations, lap {res_a.lap_time_s:.2f} s; for "
                      "information", {"iterations": res_a.iterations,
                                      "converged": res_a.converged}))
    racer, limits_spec = get_vehicle("racer"), TimingSpec(mode="limits")
    wl = plan_trajectory(track, timing=limits_spec, limits=racer.limits).limits_timing
    assert wl is not None
    cases.append(Case("limits_racer", "15 gates, within limits (racer)",
                      median_ms(lambda: plan_trajectory(track, timing=limits_spec,
                                                        limits=racer.limits),
                                reps(100), warm(3)), None, None,
                      f"{wl.iterations} rounds, lap {wl.lap_time_s:.2f} s (best constant speed "
                      f"{wl.constant_lap_time_s:.2f} s); for information",
                      {"iterations": wl.iterations, "converged": wl.converged,
                       "lap_time_s": wl.lap_time_s,
                       "constant_lap_time_s": wl.constant_lap_time_s}))

    # d. scaling with the number of gates.
    for n in SCALING_SIZES:
        tr = lissajous_track(n)
        Tn = constant_speed_durations(tr, SPEED_MPS)
        kept = MinSnapPlanner(PlannerOptions(yaw="zero"))
        sol = kept.solve(tr, Tn)
        r = reps(1000 if n < 1000 else 200)
        ms = median_ms(lambda p=kept, t=tr, d=Tn: p.solve(t, d), r, warm(10))
        cold = median_ms(lambda t=tr, d=Tn: MinSnapPlanner(PlannerOptions(yaw="zero")).solve(
            t, d), max(3, r // 4), warm(3))
        per_gate = 1e3 * ms / n
        cases.append(Case(f"scaling_{n}", f"{n} gates (Lissajous), kept planner", ms,
                          20.0 if n == 1000 else None, sol.method,
                          f"{per_gate:.1f} us/gate; cold {cold:.3g} ms",
                          {"us_per_gate": per_gate, "cold_ms": cold, "n_gates": n}))

    # e. sampling.
    traj = base_sol.trajectory
    t = np.linspace(0.0, traj.duration_s, N_SAMPLES)
    cases.append(Case("sampling_10k", f"evaluate_up_to(t, 4) at {N_SAMPLES} times",
                      median_ms(lambda: traj.evaluate_up_to(t, 4), reps(500), warm(20)), 2.0,
                      None, "position..snap, 16 segments"))
    return cases, base_sol


def main(argv: list[str] | None = None) -> int:
    args, pinned = start(__doc__, "few repetitions (smoke test)", argv)
    cases, _ = run(args.quick)
    env = {"python": platform.python_version(), "numpy": np.__version__,
           "pinned_cpu": 0 if pinned else None, "blas_threads": 1, "quick": args.quick}
    if args.json:
        out = {"environment": env, "cases": {c.key: {
            "label": c.label, "median_ms": c.median_ms, "target_ms": c.target_ms,
            "passed": c.passed, "method": c.method, "note": c.note, **c.extra}
            for c in cases}}
        print(json.dumps(out, indent=2))
        return 0
    print(f"trackdesigner planner benchmarks - medians, python {env['python']}, numpy "
          f"{env['numpy']}, 1 BLAS thread, "
          + ("pinned to CPU 0 (os.sched_setaffinity)" if pinned else "NOT pinned (no "
             "os.sched_setaffinity on this platform)")
          + (", QUICK run (few repetitions)" if args.quick else ""))
    width = max(len(c.label) for c in cases)
    print(f"{'case':<{width}} | {'median':>10} | {'target':>9} | pass/fail | notes")
    print("-" * (width + 50))
    for c in cases:
        target = "-" if c.target_ms is None else f"{c.target_ms:g} ms"
        verdict = {None: "info", True: "pass", False: "FAIL"}[c.passed]
        note = "; ".join(x for x in (f"method {c.method}" if c.method else "", c.note) if x)
        print(f"{c.label:<{width}} | {c.median_ms:>7.3f} ms | {target:>9} | {verdict:<9} | {note}")
    failed = [c.label for c in cases if c.passed is False]
    print(f"\n{len(failed)} target(s) missed" + (": " + "; ".join(failed) if failed else "."))
    print("Notes: 'kept planner' re-solves through one MinSnapPlanner (cached layouts, warm "
          "OSQP workspaces); 'cold' builds a new one per call. Times include the QP build "
          "(assembly) and the solve; fixed durations are precomputed except in the warm "
          "within-opening case, where they are recomputed for each track. Sampling uses "
          "sorted times (a flight log's); shuffled times take about 3x longer.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
