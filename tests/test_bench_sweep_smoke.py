"""Smoke test of the sweep benchmark: it runs a short sweep of the built-in track and reports
its figures (no timings asserted: a busy test machine says nothing about the code's speed)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def test_the_sweep_benchmark_reports_its_runs() -> None:
    proc = subprocess.run([sys.executable, str(BENCH / "bench_sweep.py"), "--quick", "--runs",
                           "4", "--json"], capture_output=True, text=True, timeout=600,
                          check=False)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["runs"] == 4 and report["workers"] == 2 and report["backend"] == "process"
    assert 0.0 <= report["success_rate"] <= 1.0 and report["runs_per_s"] > 0
    assert report["lap_time_s"]["mean"] is None or report["lap_time_s"]["mean"] > 10.0
