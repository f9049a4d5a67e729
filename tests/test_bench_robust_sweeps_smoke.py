"""Smoke test of the robustness-sweep benchmark: two runs of each goal's sweep, reported with
the goal each is judged by (no timings and no success rates asserted: two runs say nothing
about a rate over a hundred)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def test_the_robustness_sweep_benchmark_reports_every_goal() -> None:
    proc = subprocess.run([sys.executable, str(BENCH / "bench_robust_sweeps.py"), "--runs",
                           "2", "--json"], capture_output=True, text=True,
                          timeout=1200, check=False)
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(proc.stdout)["rows"]
    assert [r["case"].split(",")[0] for r in rows] == ["built-in", "AlphaPilot final",
                                                        "lsy 2025/26"]
    for r in rows:
        assert r["runs"] == 2 and 0.0 <= r["success_rate"] <= 1.0
        assert isinstance(r["passed"], bool)
    assert rows[2]["lap_goal_s"] == 4.9 and rows[0]["lap_goal_s"] is None
