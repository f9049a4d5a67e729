"""Flying through inverted: the MPC's and the LQR's tracking where the thrust turns upside down.

Usage: ``python benchmarks/bench_full_attitude.py [--quick] [--json]``.

The ``cpc`` vehicle (rpg_time_optimal's quadrotor, no tilt limit) flies two trajectories:

* ``loop``: a vertical loop of 3 m radius through sphere waypoints (0.3 m), minimum snap at a
  constant 8 m/s (thrust up to 90 % of the max, straight down at the top), heading fixed;
* ``split_s``: the UZH Split-S waypoint task of CPC (``uzh_split_s_cpc_waypoints.json``),
  planned within 90 % of the limits (the default timing; it tilts to about 135 deg);

each with the MPC at its default rate (N = 10 at 20 Hz), at 50 Hz (N = 10, and N = 25: the same
0.5 s horizon) and the LQR at 50 Hz; ``--quick`` flies the loop with the default MPC only.
Reported per flight: outcome, waypoints passed, max tilt (deg), position RMSE and max (m), the
OSQP steps and the controller's solve time. Nothing is asserted (figures, not a test).
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import replace
from pathlib import Path

from common import start  # benchmarks/common.py

from trackdesigner.app.flight import FlightSpec, Plan, build_controller, new_simulation, plan_flight
from trackdesigner.core.planning.minsnap import PlannerOptions
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.track.model import Gate, StartPose, Track
from trackdesigner.core.vehicle.params import get_vehicle
from trackdesigner.io.files import load_track

SPLIT_S = (Path(__file__).resolve().parents[1] / "trackdesigner" / "data" / "tracks"
           / "uzh_split_s_cpc_waypoints.json")
SETUPS = (("mpc", 20.0, 10), ("mpc", 50.0, 10), ("mpc", 50.0, 25), ("lqr", 50.0, 0))


def loop_track(radius: float = 3.0, centre_z: float = 6.0, points: int = 8) -> Track:
    """A vertical loop in the x-z plane (as ``tests/core/helpers.vertical_loop_track``)."""
    bottom = centre_z - radius
    pts = [(-8.0, 0.0, bottom), (-3.0, 0.0, bottom)]
    for k in range(1, points):
        th = 2 * math.pi * k / points
        pts.append((radius * math.sin(th), 0.0, centre_z - radius * math.cos(th)))
    pts += [(3.0, 0.0, bottom), (9.0, 0.0, bottom)]
    gates = tuple(Gate(p, shape="sphere", radius_m=0.3, name=f"W{i}") for i, p in enumerate(pts))
    return Track("vertical loop", gates, start=StartPose((-14.0, 0.0, bottom), 0.0))


def plans() -> dict[str, Plan]:
    """The two flights, planned."""
    cpc = get_vehicle("cpc")
    opts = PlannerOptions(hover=True, yaw="zero")
    loop = loop_track()
    spec = FlightSpec(vehicle="cpc", planner=opts, timing_mode="speed", speed_mps=8.0)
    loop_traj = plan_trajectory(loop, opts, TimingSpec(speed_mps=8.0)).trajectory
    return {"loop": Plan(loop, cpc, loop_traj, spec),
            "split_s": plan_flight(load_track(SPLIT_S), FlightSpec(vehicle="cpc"))}


def fly(plan: Plan, controller: str, rate_hz: float, horizon: int) -> dict[str, object]:
    """One flight's figures."""
    spec = replace(plan.spec, controller=controller, mpc_rate_hz=rate_hz, lqr_rate_hz=rate_hz,
                   mpc_horizon=max(horizon, 1))
    ctrl = build_controller(plan.vehicle, spec)
    sim = new_simulation(replace(plan, spec=spec), controller=ctrl)
    m = sim.run().metrics
    return {"outcome": m["outcome"], "passed": f"{m['gates_passed']}/{m['gates_total']}",
            "max_tilt_deg": m["max_tilt_deg"], "rmse_m": m["rmse_position_m"],
            "max_m": m["max_position_error_m"], "osqp_steps": getattr(ctrl, "solver_calls", 0),
            "steps": sim.k, "solve_ms_p50": m["controller_solve_ms_p50"],
            "solve_ms_p99": m["controller_solve_ms_p99"], "fallbacks": m["controller_fallbacks"]}


def main() -> int:
    args, _ = start(__doc__, "the loop with the default MPC only")
    cases: dict[str, dict[str, object]] = {}
    for name, plan in plans().items():
        if args.quick and name != "loop":
            continue
        for controller, rate, horizon in SETUPS[:1] if args.quick else SETUPS:
            label = f"{controller} {rate:.0f} Hz" + (f" N={horizon}" if horizon else "")
            cases[f"{name}: {label}"] = fly(plan, controller, rate, horizon)
    if args.json:
        print(json.dumps({"cases": cases}, indent=1))
        return 0
    print(f"{'flight':32s} {'outcome':9s} {'passed':7s} {'tilt':>6s} {'RMSE':>6s} {'max':>6s} "
          f"{'OSQP':>8s} {'p99 ms':>7s}")
    for key, c in cases.items():
        print(f"{key:32s} {c['outcome']!s:9s} {c['passed']!s:7s} {c['max_tilt_deg']:6.1f} "
              f"{c['rmse_m']:6.3f} {c['max_m']:6.3f} {c['osqp_steps']!s:>3s}/{c['steps']!s:<4s} "
              f"{c['solve_ms_p99']:7.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
