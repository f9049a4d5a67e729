"""Issue 14's robustness goals as sweeps: success rate and lap time under randomisation.

Usage: ``python benchmarks/bench_robust_sweeps.py [--quick] [--runs N] [--workers K] [--json]``.

* The built-in track and the AlphaPilot final course with the racer at the within-limits
  timing (the MPC with its observer), in a 2 m/s mean wind from a random direction per run
  with 1 m/s gusts, 2 cm position noise, lsy level-2 gates (+-0.15 m x/y, +-0.1 m z,
  +-0.2 rad yaw) and +-10 % mass: goal >= 95 % success over 100 runs.
* lsy_drone_racing 2025/26 with the crazyflie, level-2 gates and +-10 % mass: the race line
  at 80 % of the limits through the gate centres, flown by the MPC at N = 50 and 100 Hz:
  goal >= 95 % success at a mean lap <= 4.9 s over 100 runs (lsy's best published run: 4.90 s
  at 55 %; its controllers see the perturbed gates only close by, this planner knows them).

Each sweep runs on ``--workers`` processes (default 2: both cores; not pinned). The same
settings as ``trackdesigner sweep`` with the options in docs/sweeps.md (there, the yaw is
``11.46`` degrees: lsy's 0.2 rad). ``--case TEXT`` runs only the sweeps whose name has TEXT.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

from common import start  # benchmarks/common.py

from trackdesigner.app.flight import FlightSpec
from trackdesigner.app.sweep import Perturbation, SweepSpec, run_sweep
from trackdesigner.core.sim.disturbances import parse_noise, parse_wind
from trackdesigner.io.builtin import default_track
from trackdesigner.io.files import load_track

TRACKS = Path(__file__).resolve().parents[1] / "trackdesigner" / "data" / "tracks"
RUNS, QUICK_RUNS = 100, 4
SUCCESS_GOAL, LSY_LAP_GOAL_S = 0.95, 4.9
LSY_MARGIN = 0.8  # of the crazyflie's limits (at 0.85: 92 %, 7 of 8 failures frames)


def cases() -> list[tuple[str, Any, FlightSpec, Perturbation, float | None]]:
    """(name, track, flight, perturbation, mean-lap goal) for every goal."""
    # frame_border_m None: each gate's own border, as the command line flies them
    windy = FlightSpec(vehicle="racer", controller="mpc", wind=parse_wind("2,0,0,1"),
                       noise=parse_noise("0.02"), frame_border_m=None)
    lsy = FlightSpec(vehicle="crazyflie", controller="mpc", timing_mode="race",
                     limit_margin=LSY_MARGIN, race_gates="centre", mpc_horizon=50,
                     mpc_rate_hz=100.0,
                     frame_border_m=None)
    level2 = Perturbation.lsy_level2(mass_pct=10.0)
    return [("built-in, racer, within limits", default_track(), windy, level2, None),
            ("AlphaPilot final, racer, within limits",
             load_track(TRACKS / "alphapilot_2019_final_challenge.json"), windy, level2, None),
            ("lsy 2025/26, crazyflie, race line",
             load_track(TRACKS / "lsy_drone_racing_2025_26.json"), lsy, level2, LSY_LAP_GOAL_S)]


def options(p: Any) -> None:
    p.add_argument("--runs", type=int, default=None, help=f"runs per sweep (default {RUNS}, "
                                                          f"--quick {QUICK_RUNS})")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--case", default="", help="only the sweeps whose name has this text")


def main() -> int:
    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    args, _ = start(__doc__, f"{QUICK_RUNS} runs per sweep (the goals are for {RUNS})",
                    options=options)
    if affinity is not None:  # start() pins to one core; the workers need every core
        os.sched_setaffinity(0, affinity)
    runs = args.runs or (QUICK_RUNS if args.quick else RUNS)
    rows = []
    for name, track, flight, perturbation, lap_goal in cases():
        if args.case.lower() not in name.lower():
            continue
        spec = SweepSpec(track, flight, runs=runs, seed=0, perturbation=perturbation)
        s = run_sweep(spec, workers=args.workers).summary
        lap = s["lap_time_s"]["mean"]
        passed = s["success_rate"] >= SUCCESS_GOAL and (
            lap_goal is None or (lap is not None and lap <= lap_goal))
        rows.append({"case": name, "runs": runs, "success_rate": s["success_rate"],
                     "lap_time_s": s["lap_time_s"], "crash_reasons": s["crash_reasons"],
                     "wall_time_s": s["wall_time_s"], "lap_goal_s": lap_goal,
                     "passed": passed})
    if args.json:
        print(json.dumps({"rows": rows}))
        return 0
    print(f"robustness sweeps, {runs} runs each, {args.workers} processes")
    for r in rows:
        lap = r["lap_time_s"]
        laps = "-" if lap["mean"] is None else f"mean {lap['mean']:.2f} s, p90 {lap['p90']:.2f} s"
        goal = f">= {SUCCESS_GOAL:.0%}" + (f" at <= {r['lap_goal_s']:.1f} s" if r["lap_goal_s"]
                                          else "")
        print(f"{r['case']:<40} success {100 * r['success_rate']:5.1f} %  lap {laps}  "
              f"failures {r['crash_reasons'] or 'none'}  ({r['wall_time_s']:.0f} s)  "
              f"goal {goal}: {'pass' if r['passed'] else 'FAIL'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
