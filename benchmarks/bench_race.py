"""Race lines against the published time-optimal laps, and flown by the MPC in the simulator.

Usage: ``python benchmarks/bench_race.py [--quick] [--json] [--track NAME ...] [--figures DIR]``.

For each published layout in ``trackdesigner/data/tracks`` (sources in its SOURCES.md), with
the vehicle it was published for, it plans

* the within-limits minimum-snap plan (the default timing, 90 % of the limits), and
* the race line (``--race``: gates as sets, ``RACE_PIECES`` pieces per segment, 95 % of the
  limits), timing its planning on one pinned core, and the one-piece preview;

and flies the race line with the MPC in the simulator (the referee counts every gate or
waypoint tolerance). Two tasks are also run as published:

* ``split-s (CPC task)``: ``uzh_split_s_cpc_waypoints``, 19 waypoints with a 0.3 m tolerance
  and the end point, the ``cpc`` quadrotor, ending at the last waypoint at speed (no hover),
  against CPC's 17.56 s (Foehn et al. 2021), AOS's 17.93 s and the point-mass bound 19.2 s;
* ``UZH 7 gates``: ``uzh_split_s_togt_gates`` flown once round (7 gates) from the start,
  against TOGT's 8.23 s on its own 7-gate UZH track (a different file: see SOURCES.md).

Printed per line besides: its smallest gate depth (how far past a gate's plane it goes before
it may turn back, m), its backward passes through an opening, and the flight's largest tilt
against a declared tilt limit ("!": beyond it; issue 24).

Goals (issue 13): the CPC task within 10 % of 17.56 s (<= 19.3 s) and planned in <= 20 s; the
7 gates <= 9.0 s; every corpus race line at least 25 % faster than the within-limits plan and
flown clean. ``--figures DIR`` draws each track's top and side view coloured by speed, the
minimum-snap plan in grey (``docs/race/``). ``--quick`` plans only the two tasks, no flights.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from common import start  # benchmarks/common.py

from trackdesigner.app.flight import FlightSpec, new_simulation, plan_flight
from trackdesigner.app.summary import race_summary
from trackdesigner.core.control.mpc import RACE_MPC
from trackdesigner.core.planning.minsnap import PlannerOptions
from trackdesigner.core.planning.pipeline import RACE_LIMIT_MARGIN
from trackdesigner.core.planning.race import RACE_PIECES
from trackdesigner.core.track.model import Track
from trackdesigner.io.files import load_track

TRACKS = Path(__file__).resolve().parents[1] / "trackdesigner" / "data" / "tracks"
VEHICLE_BY_PREFIX = {"lsy": "cf21B_500", "iros": "crazyflie", "uzh": "cpc", "bit": "cpc",
                     "alphapilot": "racer", "flightgoggles": "racer"}
MAX_FLIGHT_S = 200.0
ANCHORS = {  # task -> (published lap s, who)
    "split-s (CPC task)": (17.56, "CPC, Foehn et al. 2021 (AOS 17.93 s, PMM 19.2 s)"),
    "UZH 7 gates": (8.23, "TOGT, Qin et al. 2024, on its own 7-gate UZH track"),
}
GOALS = {"split-s (CPC task)": 19.3, "UZH 7 gates": 9.0}


def vehicle_for(stem: str) -> str:
    return next((v for p, v in VEHICLE_BY_PREFIX.items() if stem.startswith(p)), "racer")


def _lap(plan: Any) -> float:
    return float(plan.trajectory.gate_times_s[-1])


def run_one(name: str, track: Track, vehicle: str, *, hover: bool, fly: bool,
            preview: bool) -> dict[str, Any]:
    """The within-limits plan, the race line (timed), its preview and its MPC flight."""
    planner = PlannerOptions(hover=hover)
    base = FlightSpec(vehicle=vehicle, controller="mpc", planner=planner)
    row: dict[str, Any] = {"track": name, "vehicle": vehicle, "passages": len(track.passages)}
    t0 = time.perf_counter()
    limits = plan_flight(track, base, max_flight_s=MAX_FLIGHT_S)
    row["limits_ms"] = (time.perf_counter() - t0) * 1e3
    row["limits_lap_s"] = _lap(limits)
    spec = replace(base, timing_mode="race", limit_margin=RACE_LIMIT_MARGIN,
                   mpc_horizon=RACE_MPC.horizon, mpc_rate_hz=RACE_MPC.rate_hz)
    t0 = time.perf_counter()
    race = plan_flight(track, spec, max_flight_s=MAX_FLIGHT_S)
    row["race_ms"] = (time.perf_counter() - t0) * 1e3
    rep = race.feasibility
    assert rep is not None and race.race is not None
    row.update(race_lap_s=_lap(race), race_flight_s=race.trajectory.duration_s,
               feasible=bool(rep.feasible),
               first_problem=next((v.describe() for v in rep.violations), None),
               max_tilt_deg=float(np.degrees(rep.max_tilt_rad)),
               max_speed_mps=float(rep.max_speed_mps), iterations=race.race.iterations,
               touch_ups=race.race.touch_ups,
               rotor_peak_fraction=race.race.rotor_peak_fraction,
               rotor_floor_fraction=race.race.rotor_floor_fraction)
    margins = race_summary(race.race, race.trajectory).get("margins", {})
    row.update(min_gate_depth_m=margins.get("min_gate_depth_m"),
               short_gates=margins.get("short_gates"),
               backward_passes=margins.get("backward_passes"))
    row["faster"] = 1.0 - row["race_lap_s"] / row["limits_lap_s"]
    if preview:
        t0 = time.perf_counter()
        one = plan_flight(track, replace(spec, pieces=1), max_flight_s=MAX_FLIGHT_S)
        row["preview_ms"] = (time.perf_counter() - t0) * 1e3
        row["preview_lap_s"] = _lap(one)
    if fly:
        m = new_simulation(race).run().metrics  # logged: the flown tilt
        row["flight"] = {"gates_passed": m["gates_passed"], "of": m["gates_total"],
                         "outcome": m["outcome"], "crash_reason": m["crash_reason"],
                         "crash_detail": m.get("crash_detail"),
                         "rmse_position_m": m["rmse_position_m"],
                         "max_position_error_m": m["max_position_error_m"],
                         "max_tilt_deg": m["max_tilt_deg"],
                         "tilt_limit_deg": m.get("tilt_limit_deg"),
                         "tilt_limit_exceeded": m.get("tilt_limit_exceeded")}
    row["_plans"] = (limits, race)
    return row


def _rotors(row: dict[str, Any]) -> str:
    """The rotors' range along the line, % of a rotor's max ('-' without a mixer)."""
    lo, hi = row["rotor_floor_fraction"], row["rotor_peak_fraction"]
    return "-" if np.isnan(hi) else f"{100 * lo:.0f}-{100 * hi:.0f}"


def figure(row: dict[str, Any], out: Path) -> Path:
    """Top and side view of the race line coloured by speed, the within-limits plan grey."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    limits, race = row["_plans"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5), gridspec_kw={"width_ratios": [1.3, 1]})
    t = np.linspace(0.0, race.trajectory.duration_s, 3000)
    p, v = race.trajectory.evaluate(t), race.trajectory.evaluate(t, 1)
    speed = np.linalg.norm(v, axis=1)
    q = limits.trajectory.evaluate(np.linspace(0.0, limits.trajectory.duration_s, 3000))
    gates = np.array([g.position for g in race.track.gates])
    for ax, (i, j), label in ((axes[0], (0, 1), ("x (m)", "y (m)")),
                              (axes[1], (0, 2), ("x (m)", "z (m)"))):
        ax.plot(q[:, i], q[:, j], color="0.7", lw=1.5, label="within limits (min snap)")
        segs = np.stack([p[:-1][:, [i, j]], p[1:][:, [i, j]]], axis=1)
        lc = LineCollection(segs, cmap="viridis", linewidths=2.2)
        lc.set_array(speed[:-1])
        ax.add_collection(lc)
        ax.scatter(gates[:, i], gates[:, j], marker="s", s=28, color="k", zorder=3,
                   label="gates")
        ax.set_xlabel(label[0])
        ax.set_ylabel(label[1])
        ax.set_aspect("equal", adjustable="datalim")
        ax.autoscale_view()
    fig.colorbar(lc, ax=axes, label="speed (m/s)", shrink=0.8)
    axes[0].legend(loc="best", fontsize=8)
    fig.suptitle(f"{row['track']} ({row['vehicle']}): race line {row['race_lap_s']:.2f} s, "
                 f"within limits {row['limits_lap_s']:.2f} s")
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{row['track'].replace(' ', '_').replace('(', '').replace(')', '')}.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def tasks() -> list[tuple[str, Track, str, bool]]:
    """The two published tasks: (name, track, vehicle, hover)."""
    cpc = load_track(TRACKS / "uzh_split_s_cpc_waypoints.json")
    togt = load_track(TRACKS / "uzh_split_s_togt_gates.json")
    return [("split-s (CPC task)", cpc, "cpc", False),
            ("UZH 7 gates", replace(togt, laps=1), "cpc", False)]


def _options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--track", action="append", metavar="NAME",
                   help="corpus tracks to run (file stems; repeatable; default all)")
    p.add_argument("--figures", metavar="DIR", help="write one figure per track here")


def main(argv: list[str] | None = None) -> int:
    args, pinned = start(__doc__, "the two published tasks only, no flights", argv, _options)
    rows = [run_one(n, t, v, hover=h, fly=not args.quick, preview=True)
            for n, t, v, h in tasks()]
    if not args.quick:
        paths = sorted(TRACKS.glob("*.json"))
        if args.track:
            paths = [p for p in paths if p.stem in set(args.track)]
        rows += [run_one(p.stem, load_track(p), vehicle_for(p.stem), hover=True, fly=True,
                         preview=False) for p in paths]
    if args.figures:
        for r in rows:
            r["figure"] = str(figure(r, Path(args.figures)))
    for r in rows:
        r.pop("_plans")
    if args.json:
        print(json.dumps({"pinned": pinned, "pieces": RACE_PIECES, "rows": rows}))
        return 0
    print(f"race lines ({RACE_PIECES} pieces per segment, {RACE_LIMIT_MARGIN:.0%} of the "
          f"limits), one core: {pinned}")
    print(f"{'task / track':<34} {'veh':<9} {'race s':>7} {'limits s':>8} {'faster':>6} "
          f"{'plan s':>7} {'tilt':>5} {'rotors %':>8} {'ok':>3} {'MPC flight':>24} {'rmse m':>6}"
          f" {'depth m':>7} {'back':>4} {'flown tilt':>10}")
    for r in rows:
        fl = r.get("flight")
        flight = "-" if fl is None else f"{fl['gates_passed']}/{fl['of']} {fl['outcome']}"
        rmse = "-" if fl is None else f"{fl['rmse_position_m']:.3f}"
        depth = "-" if r.get("min_gate_depth_m") is None else f"{r['min_gate_depth_m']:.2f}"
        flown = "-" if fl is None else (
            f"{fl['max_tilt_deg']:.0f}" + ("" if fl.get("tilt_limit_deg") is None
                                           else f"/{fl['tilt_limit_deg']:.0f}"
                                           + ("!" if fl.get("tilt_limit_exceeded") else "")))
        print(f"{r['track']:<34} {r['vehicle']:<9} {r['race_lap_s']:7.2f} "
              f"{r['limits_lap_s']:8.2f} {r['faster']:6.0%} {r['race_ms'] / 1e3:7.1f} "
              f"{r['max_tilt_deg']:5.0f} "
              f"{_rotors(r):>8} {'yes' if r['feasible'] else 'NO':>3} "
              f"{flight:>24} {rmse:>6} {depth:>7} {r.get('backward_passes', '-')!s:>4} "
              f"{flown:>10}")
    for r in rows:
        if r.get("first_problem"):
            print(f"  {r['track']}: {r['first_problem']}")
    print()
    for r in rows:
        if r["track"] in ANCHORS:
            lap, who = ANCHORS[r["track"]]
            print(f"{r['track']}: {r['race_lap_s']:.2f} s against {lap:.2f} s ({who}): "
                  f"{r['race_lap_s'] / lap - 1:+.1%}; goal <= {GOALS[r['track']]:.1f} s; "
                  f"planned in {r['race_ms'] / 1e3:.1f} s (goal 20 s), one-piece preview "
                  f"{r['preview_ms'] / 1e3:.2f} s ({r['preview_lap_s']:.2f} s)")
    corpus = [r for r in rows if r["track"] not in ANCHORS]
    if corpus:
        fast = sum(1 for r in corpus if r["faster"] >= 0.25)
        clean = sum(1 for r in corpus if r["feasible"]
                    and r.get("flight", {}).get("outcome") == "finished")
        print(f"corpus: {fast}/{len(corpus)} race lines >= 25 % faster than within limits; "
              f"{clean}/{len(corpus)} certified and flown clean (goal: all)")
        short = sum(1 for r in rows if r.get("short_gates") or r.get("backward_passes"))
        over = sum(1 for r in rows if (r.get("flight") or {}).get("tilt_limit_exceeded"))
        print(f"margins: {short} race lines with a gate passed short of its depth or backwards; "
              f"{over} flights beyond a declared tilt limit (goal: 0 and 0)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
