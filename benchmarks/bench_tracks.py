"""Fly the published race layouts: is each plan flyable, and does the MPC fly it clean?

Usage: ``python benchmarks/bench_tracks.py [--quick] [--json] [--track NAME ...]``.

For every track in ``trackdesigner/data/tracks`` (sources in its SOURCES.md), with the default
settings (timing within the vehicle's limits, minimum snap through the gate centres) and the
vehicle the layout was published for (lsy and IROS: the crazyflie; UZH, TOGT, CPC, Fast-fly:
the ``cpc`` quadrotor; FlightGoggles/AlphaPilot: the racer), it reports:

* the plan: lap time, mean speed, planning time, whether it is within the vehicle's limits,
  and whether it is flyable (the continuous-time clearance check: ground, arena, frames,
  obstacles);
* the referee run on the reference path itself (sampled at 1 kHz, the vehicle's radius):
  passages made and the first contact, if any;
* the MPC flight in the simulator: gates passed, outcome, what was hit.

The goal (issue 12) is every row flyable and flown clean; the table says where that holds.
Planning time is one run's wall time on one core (pinned), the rest are outcomes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from common import start  # benchmarks/common.py

from trackdesigner.app.flight import FlightSpec, drone_radius_m, new_simulation, plan_flight
from trackdesigner.core.errors import TrackDesignerError
from trackdesigner.core.sim.referee import RaceConfig, Referee
from trackdesigner.io.files import load_track

TRACKS = Path(__file__).resolve().parents[1] / "trackdesigner" / "data" / "tracks"
VEHICLE_BY_PREFIX = {"lsy": "crazyflie", "iros": "crazyflie", "uzh": "cpc", "bit": "cpc",
                     "alphapilot": "racer", "flightgoggles": "racer"}
MAX_FLIGHT_S = 200.0


def vehicle_for(stem: str) -> str:
    return next((v for p, v in VEHICLE_BY_PREFIX.items() if stem.startswith(p)), "racer")


def referee_on_reference(track: Any, traj: Any, radius_m: float) -> dict[str, Any]:
    """The referee's verdict on the planned path itself (no controller, no physics)."""
    t = np.append(np.arange(0.0, traj.duration_s, 1e-3), traj.duration_s)
    p = traj.evaluate(t)
    # The trajectory ends ON the last gate's plane (the paper's: no braking after it); 10 ms
    # more along the final velocity, as the flight goes on, lets the referee see it crossed.
    p = np.vstack([p, p[-1] + 0.01 * traj.evaluate(traj.duration_s, 1)])
    t = np.append(t, traj.duration_s + 0.01)
    ref = Referee(track, RaceConfig(drone_radius_m=radius_m))
    ref.update(p, t)
    return {"passages": ref.gates_passed, "of": ref.gates_total,
            "contact": ref.crash_detail if ref.crashed else None}


def fly_one(path: Path, quick: bool) -> dict[str, Any]:
    track = load_track(path)
    vehicle = vehicle_for(path.stem)
    spec = FlightSpec(vehicle=vehicle, controller="mpc")
    row: dict[str, Any] = {"track": path.stem, "gates": len(track.gates),
                           "passages": len(track.passages), "vehicle": vehicle}
    t0 = time.perf_counter()
    try:
        plan = plan_flight(track, spec, max_flight_s=MAX_FLIGHT_S)
    except TrackDesignerError as exc:
        row.update(plan_error=str(exc), plan_ms=(time.perf_counter() - t0) * 1e3)
        return row
    row["plan_ms"] = (time.perf_counter() - t0) * 1e3
    traj, report = plan.trajectory, plan.feasibility
    length = float(np.sum(np.linalg.norm(np.diff(traj.evaluate(
        np.linspace(0.0, traj.duration_s, 2000)), axis=0), axis=1)))
    lt = plan.limits_timing
    row.update(constant_speed_flight_s=lt.constant_lap_time_s if lt is not None else None)
    row.update(lap_s=float(traj.gate_times_s[-1]), flight_s=traj.duration_s,
               mean_speed_mps=length / traj.duration_s,
               within_limits=report.within_limits if report else None,
               flyable=report.flyable if report else None,
               first_problem=next((v.describe() for v in report.violations), None)
               if report else None)
    row["reference"] = referee_on_reference(track, traj, drone_radius_m(plan.vehicle))
    if not quick:
        result = new_simulation(plan, log_flight=False).run()
        m = result.metrics
        row["flight"] = {"gates_passed": m["gates_passed"], "of": m["gates_total"],
                         "outcome": m["outcome"], "crash_reason": m["crash_reason"]}
    return row


def _options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--track", action="append", metavar="NAME",
                   help="only these tracks (file stems; repeatable)")


def main(argv: list[str] | None = None) -> int:
    args, pinned = start(__doc__, "plan and referee only, no MPC flight", argv, _options)
    paths = sorted(TRACKS.glob("*.json"))
    if args.track:
        paths = [p for p in paths if p.stem in set(args.track)]
    rows = [fly_one(p, args.quick) for p in paths]
    if args.json:
        print(json.dumps({"pinned": pinned, "tracks": rows}))
        return 0
    print(f"published tracks, default settings (within limits), one core: {pinned}")
    print("(lap: to the last passage; flight: with the braking to a hover after it)")
    print("(const: the flight at the best constant speed within the same margin, the paper's "
          "timing, bisected)")
    print(f"{'track':<36} {'veh':<9} {'lap s':>7} {'flight':>7} {'const':>7} {'m/s':>5} "
          f"{'plan ms':>8} "
          f"{'limits':>6} {'flyable':>7} {'ref path':>9} {'MPC flight':>22}")
    for r in rows:
        if "plan_error" in r:
            print(f"{r['track']:<36} {r['vehicle']:<9} plan refused: {r['plan_error'][:70]}")
            continue
        ref = r["reference"]
        refs = f"{ref['passages']}/{ref['of']}" + ("" if ref["contact"] is None else " hit")
        fl = r.get("flight")
        flight = "-" if fl is None else f"{fl['gates_passed']}/{fl['of']} {fl['outcome']}"
        const = r.get("constant_speed_flight_s")
        const_s = f"{const:7.2f}" if const is not None else f"{'-':>7}"
        print(f"{r['track']:<36} {r['vehicle']:<9} {r['lap_s']:7.2f} {r['flight_s']:7.2f} "
              f"{const_s} {r['mean_speed_mps']:5.2f} {r['plan_ms']:8.1f} "
              f"{'yes' if r['within_limits'] else 'NO':>6} {'yes' if r['flyable'] else 'NO':>7} "
              f"{refs:>9} {flight:>22}")
    problems = [r for r in rows if r.get("first_problem")]
    for r in problems:
        print(f"  {r['track']}: {r['first_problem']}")
    clean = sum(1 for r in rows if r.get("flyable") and r.get("flight", {}).get("outcome")
                == "finished")
    print(f"{clean}/{len(rows)} flyable and flown clean (goal: all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
