"""MPC solve time and closed-loop speed.

Usage: ``python benchmarks/bench_mpc.py [--quick] [--json]``.

The racer flies the built-in track at 11 m/s (constant-speed timing) with the MPC, drag
compensated, in two set-ups: the paper's (N = 10 at 20 Hz) and N = 20 at 100 Hz. Reported per
set-up: the controller's wall time per step (``control()``: building the vectors, the
unconstrained optimum, the bound check and, where a bound is active, OSQP), median and 99th
percentile over all steps of several flights; the share of steps that needed OSQP; and the
whole flight's real-time factor. One core (pinned to CPU 0 where possible), one BLAS thread.
Targets for the paper's set-up (the default of ``--controller mpc``): p50 <= 0.1 ms, p99 <= 1 ms,
>= 100x real time; the 100 Hz set-up is reported to show it stays affordable.
"""

from __future__ import annotations

import json
import statistics
import sys
import time

import numpy as np
from common import start  # benchmarks/common.py

from trackdesigner.core.control.mpc import MPCConfig, MPCController
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.sim.simulation import Simulation
from trackdesigner.core.vehicle.params import get_vehicle
from trackdesigner.io.builtin import default_track

SETUPS = {"paper N=10 @ 20 Hz": MPCConfig(horizon=10, rate_hz=20.0),
          "N=20 @ 100 Hz": MPCConfig(horizon=20, rate_hz=100.0)}


def main() -> int:
    args, _ = start(__doc__, "one flight per set-up")
    track, racer = default_track(), get_vehicle("racer")
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=11.0)).trajectory
    flights = 1 if args.quick else 4
    report = {}
    for name, cfg in SETUPS.items():
        Simulation(track, traj, racer, MPCController(racer, cfg)).run()  # warm-up
        solve, factors, osqp_share, gates = [], [], [], []
        for seed in range(flights):
            mpc = MPCController(racer, cfg)
            sim = Simulation(track, traj, racer, mpc, rng=np.random.default_rng(seed))
            t0 = time.perf_counter()
            res = sim.run()
            wall = time.perf_counter() - t0
            solve.append(res.solve_ms)
            factors.append(res.metrics["sim_time_s"] / wall)
            osqp_share.append(mpc.solver_calls / max(1, res.solve_ms.size))
            gates.append(res.metrics["gates_passed"])
        ms = np.concatenate(solve)
        report[name] = {"solve_ms_p50": float(np.percentile(ms, 50)),
                        "solve_ms_p99": float(np.percentile(ms, 99)),
                        "osqp_share": statistics.mean(osqp_share),
                        "realtime_factor": statistics.median(factors),
                        "gates_passed": min(gates), "steps": int(ms.size)}
    if args.json:
        print(json.dumps(report))
        return 0
    print("MPC on the built-in track at 11 m/s, racer, drag compensated; one core")
    print(f"{'set-up':<20} | {'p50 ms':>7} | {'p99 ms':>7} | {'OSQP steps':>10} | "
          f"{'real time':>9} | gates")
    for name, r in report.items():
        print(f"{name:<20} | {r['solve_ms_p50']:>7.3f} | {r['solve_ms_p99']:>7.3f} | "
              f"{100 * r['osqp_share']:>9.1f}% | {r['realtime_factor']:>8.0f}x | "
              f"{r['gates_passed']}")
    paper = report["paper N=10 @ 20 Hz"]
    ok = paper["solve_ms_p50"] <= 0.1 and paper["solve_ms_p99"] <= 1.0
    fast = paper["realtime_factor"] >= 100
    print(f"targets, for the paper's set-up (the default of --controller mpc): p50 <= 0.1 ms "
          f"and p99 <= 1 ms: {'pass' if ok else 'FAIL'}; >= 100x real time: "
          f"{'pass' if fast else 'FAIL'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
