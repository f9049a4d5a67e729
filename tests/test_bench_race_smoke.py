"""Smoke test of ``benchmarks/bench_race.py --quick``: the two published tasks (the Split-S
waypoints and the 7 UZH gates, ``cpc``) planned as race lines, their within-limits plans
and one-piece previews, in its JSON."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_race.py"


def test_the_race_benchmark_reports_both_tasks() -> None:
    proc = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--json"],
                          capture_output=True, text=True, timeout=900, check=False)
    assert proc.returncode == 0, proc.stderr
    rows = {r["track"]: r for r in json.loads(proc.stdout)["rows"]}
    assert set(rows) == {"split-s (CPC task)", "UZH 7 gates"}
    for r in rows.values():
        assert r["vehicle"] == "cpc" and r["feasible"] is True
        assert 0 < r["race_lap_s"] < r["limits_lap_s"]
        assert r["preview_lap_s"] >= r["race_lap_s"] * 0.98  # the preview is not better
        assert r["max_tilt_deg"] > 90.0  # the Split-S is flown past the vertical
        assert "flight" not in r  # --quick: no flights
    assert rows["split-s (CPC task)"]["passages"] == 20
