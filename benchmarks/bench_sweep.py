"""Randomised sweep throughput: a 100-run sweep of the built-in track on 2 worker processes.

Usage: ``python benchmarks/bench_sweep.py [--quick] [--runs N] [--workers K] [--backend
process|ray] [--json]``.

The racer flies the built-in 15-gate track with the MPC at the default timing (within the
limits), in a 2 m/s mean wind from a random direction per run with 1 m/s gusts and 2 cm of
position noise, its gates perturbed as lsy_drone_racing's level 2 (+-0.15 m in x and y,
+-0.1 m in z, +-0.2 rad of yaw, uniform; the planner knows the perturbed track) and its
mass off by up to +-10 %. Each run plans and flies (no flight log). The wall time includes
starting the worker processes (spawn: each imports the package and loads the cached
kernels). Unlike the other benchmarks the process is not pinned to one core: the sweep uses
``--workers`` of them. Target: 100 runs in <= 60 s on a 2-core machine.
"""

from __future__ import annotations

import json
import os
import sys
from typing import Any

from common import start  # benchmarks/common.py

from trackdesigner.app.flight import FlightSpec
from trackdesigner.app.sweep import Perturbation, SweepSpec, run_sweep
from trackdesigner.app.warmup import notice_if_compiling
from trackdesigner.core.sim.disturbances import parse_noise, parse_wind
from trackdesigner.io.builtin import default_track

TARGET_S = 60.0
RUNS, QUICK_RUNS = 100, 10


def options(p: Any) -> None:
    p.add_argument("--runs", type=int, default=None, help=f"runs (default {RUNS}, --quick "
                                                          f"{QUICK_RUNS})")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--backend", choices=("process", "ray"), default="process")


def main() -> int:
    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    args, _ = start(__doc__, f"{QUICK_RUNS} runs (the target is for {RUNS})", options=options)
    if affinity is not None:  # start() pins to CPU 0; the workers need every core
        os.sched_setaffinity(0, affinity)
    runs = args.runs or (QUICK_RUNS if args.quick else RUNS)
    flight = FlightSpec(controller="mpc", vehicle="racer", wind=parse_wind("2,0,0,1"),
                        noise=parse_noise("0.02"))
    spec = SweepSpec(default_track(), flight, runs=runs, seed=0,
                     perturbation=Perturbation.lsy_level2(mass_pct=10.0))
    notice_if_compiling(quiet=args.json)
    result = run_sweep(spec, workers=args.workers, backend=args.backend)
    s = result.summary
    report = {"runs": runs, "workers": args.workers, "backend": args.backend,
              "cpus": os.cpu_count(), "wall_time_s": s["wall_time_s"],
              "runs_per_s": s["runs_per_s"], "success_rate": s["success_rate"],
              "lap_time_s": s["lap_time_s"], "crash_reasons": s["crash_reasons"],
              "projected_100_runs_s": 100.0 / s["runs_per_s"] if s["runs_per_s"] else None,
              "target_s": TARGET_S}
    report["passed"] = (report["projected_100_runs_s"] is not None
                        and report["projected_100_runs_s"] <= TARGET_S)
    if args.json:
        print(json.dumps(report))
        return 0
    lap = s["lap_time_s"]
    laps = ("-" if lap["mean"] is None else
            f"mean {lap['mean']:.2f} s, p50 {lap['p50']:.2f} s, p90 {lap['p90']:.2f} s")
    print(f"sweep of the built-in track: {runs} runs, racer + MPC, wind 2 m/s random "
          f"direction + 1 m/s gusts, 2 cm noise, lsy level-2 gates, mass +-10 %; "
          f"{args.workers} {args.backend} workers on {os.cpu_count()} CPUs")
    print(f"wall time      {s['wall_time_s']:.1f} s ({s['runs_per_s']:.2f} runs/s; 100 runs "
          f"~{report['projected_100_runs_s']:.0f} s, target <= {TARGET_S:.0f} s: "
          f"{'pass' if report['passed'] else 'FAIL'})")
    print(f"success rate   {100 * s['success_rate']:.1f} %")
    print(f"lap time       {laps}")
    print("failures       " + (", ".join(f"{k} {v}" for k, v in s["crash_reasons"].items())
                              or "none"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
