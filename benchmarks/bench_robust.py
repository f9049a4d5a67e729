"""Robust flight: the disturbance observer against the paper's controllers, and learning
across laps (ILC).

Usage: ``python benchmarks/bench_robust.py [--quick] [--json]``.

* **Observer** (issue 14: "on by default ... must not degrade the no-wind results"): the racer
  on the built-in track at the within-limits timing, the MPC and the LQR, with and without
  ``--no-disturbance-observer``; calm, and with 2 m/s mean wind (a random direction per run),
  1 m/s gusts and 2 cm position noise over ``RUNS`` seeds: runs finished and the position
  RMSE (median over the runs).
* **ILC** (goal: the third lap's position RMSE <= 50 % of the first's, on a 3-lap closed
  track at racing speed): the built-in track flown 3 laps within the limits, and two
  published closed tracks (TOGT's UZH gates, 3 laps; the Fast-fly loop, 3 laps), by the MPC
  with its observer, with ``--ilc`` and without: ``lap_rmse_position_m``.
"""

from __future__ import annotations

import json
import statistics
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from common import start  # benchmarks/common.py

from trackdesigner.app.flight import FlightSpec, new_simulation, plan_flight
from trackdesigner.core.sim.disturbances import NoiseConfig, WindConfig
from trackdesigner.io.builtin import default_track
from trackdesigner.io.files import load_track

TRACKS = Path(__file__).resolve().parents[1] / "trackdesigner" / "data" / "tracks"
RUNS = 10
ILC_GOAL = 0.5


def observer_rows(runs: int) -> list[dict[str, Any]]:
    """Each controller, calm and windy, with the observer and without."""
    track = default_track()
    plan = plan_flight(track, FlightSpec(vehicle="racer"))
    rows = []
    for controller in ("mpc", "lqr"):
        for windy in (False, True):
            for observer in (False, True):
                finished, rmse = 0, []
                n = runs if windy else 1
                for seed in range(n):
                    rng = np.random.default_rng(seed)
                    azimuth = rng.uniform(0.0, 2.0 * np.pi)
                    wind = (WindConfig((2.0 * np.cos(azimuth), 2.0 * np.sin(azimuth), 0.0), 1.0)
                            if windy else WindConfig())
                    spec = replace(plan.spec, controller=controller, wind=wind, seed=seed,
                                   disturbance_observer=observer,
                                   noise=NoiseConfig(0.02) if windy else NoiseConfig())
                    m = new_simulation(replace(plan, spec=spec), log_flight=False).run().metrics
                    finished += m["outcome"] == "finished"
                    rmse.append(m["rmse_position_m"])
                rows.append({"controller": controller, "wind": windy, "observer": observer,
                             "runs": n, "finished": finished,
                             "rmse_m_median": statistics.median(rmse)})
    return rows


def ilc_rows(quick: bool) -> list[dict[str, Any]]:
    """Per-lap RMSE with and without learning, on three closed 3-lap tracks."""
    tracks = [("built-in, 3 laps", replace(default_track(), laps=3), "racer")]
    if not quick:
        tracks += [("UZH Split-S, TOGT gates", load_track(TRACKS / "uzh_split_s_togt_gates.json"),
                    "cpc"),
                   ("Fast-fly loop", load_track(TRACKS / "bit_fast_fly_n7_loop.json"), "cpc")]
    rows = []
    for name, track, vehicle in tracks:
        plan = plan_flight(track, FlightSpec(vehicle=vehicle))
        laps = {}
        for ilc in (False, True):
            spec = replace(plan.spec, ilc=ilc)
            m = new_simulation(replace(plan, spec=spec), log_flight=False).run().metrics
            laps[ilc] = {"outcome": m["outcome"], "lap_rmse_m": m["lap_rmse_position_m"]}
        learned = laps[True]["lap_rmse_m"]
        ratio = learned[-1] / learned[0]
        rows.append({"track": name, "vehicle": vehicle, "plain": laps[False],
                     "ilc": laps[True], "third_over_first": ratio,
                     "passed": ratio <= ILC_GOAL and laps[True]["outcome"] == "finished"})
    return rows


def main(argv: list[str] | None = None) -> int:
    args, pinned = start(__doc__, "3 windy runs, the built-in track only for ILC", argv)
    obs = observer_rows(3 if args.quick else RUNS)
    ilc = ilc_rows(args.quick)
    if args.json:
        print(json.dumps({"pinned": pinned, "observer": obs, "ilc": ilc}))
        return 0
    print(f"disturbance observer, racer, built-in track within the limits (one core: {pinned})")
    print(f"{'controller':<10} {'conditions':<34} {'observer':<8} {'finished':>9} "
          f"{'RMSE m':>7}")
    for r in obs:
        cond = ("wind 2 m/s + 1 m/s gusts, 2 cm noise" if r["wind"] else "calm")
        print(f"{r['controller']:<10} {cond:<34} {'on' if r['observer'] else 'off':<8} "
              f"{r['finished']:>4}/{r['runs']:<4} {r['rmse_m_median']:7.4f}")
    print()
    print("learning across laps (MPC with its observer), position RMSE per lap (m)")
    for r in ilc:
        plain = ", ".join(f"{x:.4f}" for x in r["plain"]["lap_rmse_m"])
        learned = ", ".join(f"{x:.4f}" for x in r["ilc"]["lap_rmse_m"])
        print(f"{r['track']:<26} {r['vehicle']:<6} without: {plain}   with --ilc: {learned}"
              f"   lap 3 / lap 1 = {r['third_over_first']:.0%} "
              f"({'pass' if r['passed'] else 'FAIL'}, goal <= {ILC_GOAL:.0%})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
