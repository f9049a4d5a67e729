"""Closed-loop simulation speed: how many times faster than real time a whole flight runs,
and what one simulated millisecond costs against a bare physics step, timed in the same run.

Usage: ``python benchmarks/bench_sim.py [--quick] [--json]``.

The ratio (goal <= 3x, issue 14): the closed loop's wall time per simulated millisecond
(LQR with its disturbance observer, no log; one physics step per millisecond) over the bare
RK4 step of ``bench_physics.py`` (a compiled loop of ``rk4_step``), both medians.

The racer flies the built-in 15-gate track with the LQR at 50 Hz (1 kHz physics and body-rate
loop, 500 Hz attitude loop), planned at 8 m/s, with and without the per-step flight log. Each
case runs several whole flights after a warm-up (compilation excluded) and reports the median
real-time factor (simulated seconds per wall-clock second) on one core (the process is pinned
to CPU 0 where ``os.sched_setaffinity`` exists). Target: >= 100x real time.
"""

from __future__ import annotations

import json
import statistics
import sys
import time

import numpy as np
from common import start  # benchmarks/common.py

from trackdesigner.core.control.lqr import LQRController
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.sim.simulation import SimConfig, simulate
from trackdesigner.core.vehicle.params import get_vehicle
from trackdesigner.io.builtin import default_track

TARGET_REALTIME = 100.0
TARGET_RATIO = 3.0


def bare_physics_us(runs: int) -> float:
    """Median wall time (us) of one bare RK4 physics step (bench_physics.py's compiled loop)."""
    from bench_physics import DT_S, _rk4_loop  # benchmarks/bench_physics.py

    from trackdesigner.core.vehicle.dynamics import ROTOR, hover_state, pack_vehicle

    racer = get_vehicle("racer")
    params = pack_vehicle(racer)
    x0 = hover_state(racer, (0.0, 0.0, 50.0))
    cmd = x0[ROTOR:ROTOR + 4].copy()
    n = 200_000
    _rk4_loop(x0, cmd, np.zeros(3), params, DT_S, 1000)  # compile
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        _rk4_loop(x0, cmd, np.zeros(3), params, DT_S, n)
        out.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(out)


def main() -> int:
    args, pinned = start(__doc__, "one timed run per case")
    track, racer = default_track(), get_vehicle("racer")
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=8.0)).trajectory
    runs = 1 if args.quick else 5
    cases = {}
    for name, log in (("lqr_logged", True), ("lqr_no_log", False)):
        cfg = SimConfig(log=log)
        simulate(track, traj, racer, LQRController(racer), cfg)  # warm-up (compiles)
        factors, walls = [], []
        for seed in range(runs):
            t0 = time.perf_counter()
            res = simulate(track, traj, racer, LQRController(racer), cfg,
                           np.random.default_rng(seed))
            wall = time.perf_counter() - t0
            walls.append(wall)
            factors.append(res.metrics["sim_time_s"] / wall)
        cases[name] = {"realtime_factor": statistics.median(factors),
                       "wall_s": statistics.median(walls),
                       "sim_time_s": res.metrics["sim_time_s"],
                       "gates_passed": res.metrics["gates_passed"],
                       "completed": res.metrics["completed"],
                       "target": TARGET_REALTIME,
                       "passed": statistics.median(factors) >= TARGET_REALTIME}
    physics_us = bare_physics_us(max(3, runs))
    loop_us = cases["lqr_no_log"]["wall_s"] / cases["lqr_no_log"]["sim_time_s"]  # s/s = us/us
    per_ms = loop_us * 1e3  # us of wall time per simulated millisecond
    ratio = {"physics_step_us": physics_us, "closed_loop_us_per_sim_ms": per_ms,
             "ratio": per_ms / physics_us, "target": TARGET_RATIO,
             "passed": per_ms / physics_us <= TARGET_RATIO}
    if args.json:
        print(json.dumps({"pinned": pinned, "cases": cases, "per_sim_ms": ratio}))
        return 0
    print(f"closed-loop simulation, racer on the built-in track at 8 m/s, LQR 50 Hz, 1 kHz "
          f"physics; medians of {runs} flights{', pinned to CPU 0' if pinned else ''}")
    print(f"{'case':<14} | {'realtime':>9} | {'wall':>8} | {'sim time':>8} | gates | pass/fail")
    for name, c in cases.items():
        print(f"{name:<14} | {c['realtime_factor']:>8.0f}x | {c['wall_s']:>7.3f}s | "
              f"{c['sim_time_s']:>7.2f}s | {c['gates_passed']:>5} | "
              f"{'pass' if c['passed'] else 'FAIL'} (target {TARGET_REALTIME:.0f}x)")
    print(f"per simulated ms: closed loop {per_ms:.2f} us, bare physics step "
          f"{physics_us:.2f} us: {ratio['ratio']:.2f}x "
          f"({'pass' if ratio['passed'] else 'FAIL'}, target <= {TARGET_RATIO:.0f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
