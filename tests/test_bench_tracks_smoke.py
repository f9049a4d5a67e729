"""Smoke test of ``benchmarks/bench_tracks.py``: it plans the published tracks and reports
each one's plan, the referee on the reference path and (without --quick) the MPC flight."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_tracks.py"


def test_the_track_benchmark_reports_a_published_track() -> None:
    proc = subprocess.run([sys.executable, str(SCRIPT), "--json", "--track",
                           "flightgoggles_challenge_hard"], capture_output=True, text=True,
                          timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr
    (row,) = json.loads(proc.stdout)["tracks"]
    assert row["vehicle"] == "racer" and row["gates"] == 4
    assert row["lap_s"] > 0 and row["plan_ms"] > 0
    assert row["within_limits"] is True and isinstance(row["flyable"], bool)
    assert row["reference"]["of"] == 4
    assert row["flight"]["of"] == 4 and row["flight"]["outcome"] in (
        "finished", "crashed", "missed_gate", "time_limit")
