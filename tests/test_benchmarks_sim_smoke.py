"""Smoke tests of the simulator benchmarks: they run and report every case (no timings
asserted: a busy test machine says nothing about the code's speed)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _run(script: str) -> dict:
    proc = subprocess.run([sys.executable, str(BENCH / script), "--quick", "--json"],
                          capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_physics_benchmark_reports_every_case() -> None:
    cases = _run("bench_physics.py")["cases"]
    assert {"rk4_compiled", "inner_10"} <= cases.keys()
    for case in cases.values():
        assert math.isfinite(case["steps_per_s"]) and case["steps_per_s"] > 0


def test_closed_loop_benchmark_flies_the_whole_track() -> None:
    cases = _run("bench_sim.py")["cases"]
    assert set(cases) == {"lqr_logged", "lqr_no_log"}
    for case in cases.values():
        assert case["completed"] and case["gates_passed"] == 15
        assert case["realtime_factor"] > 0


def test_mpc_benchmark_reports_both_setups() -> None:
    report = _run("bench_mpc.py")
    assert set(report) == {"paper N=10 @ 20 Hz", "N=20 @ 100 Hz"}
    for r in report.values():
        assert r["solve_ms_p99"] >= r["solve_ms_p50"] > 0 and r["gates_passed"] == 15
        assert 0.0 <= r["osqp_share"] <= 1.0


def test_designer_benchmark_sees_every_drag_reach_the_client() -> None:
    cases = _run("bench_designer.py")["cases"]
    assert set(cases) == {"scene + planner", "with the live MPC flight",
                          "Split-S (repair active)"}
    for case in cases.values():
        # Every move's spline reached the client (the benchmark waits for each); the full
        # re-plans wait for the drag to pause, so there are at most as many as moves.
        assert case["moves"] == 15 and 0 <= case["solves"] <= case["moves"]
        assert math.isfinite(case["median_ms"]) and 0 < case["median_ms"] <= case["max_ms"]


def test_full_attitude_benchmark_flies_the_loop_inverted() -> None:
    cases = _run("bench_full_attitude.py")["cases"]
    assert set(cases) == {"loop: mpc 20 Hz N=10"}
    case = cases["loop: mpc 20 Hz N=10"]
    assert case["outcome"] == "finished" and case["passed"] == "11/11"
    assert case["max_tilt_deg"] > 170.0 and 0 < case["rmse_m"] <= case["max_m"]
