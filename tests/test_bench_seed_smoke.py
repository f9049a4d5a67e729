"""Smoke test of ``benchmarks/bench_seed.py``: the seed paper's own QP formulation and ours
solve the same problem (the same trajectory), and every timing is reported. Timings are not
asserted (a busy test machine says nothing about the code's speed)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_seed.py"


def test_the_seed_formulation_and_ours_agree() -> None:
    proc = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--json"],
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["track"]["gates"] == 19
    for name, ms in report["median_ms"].items():
        assert math.isfinite(ms) and ms > 0, name
    check = report["check"]
    assert check["seed_gate_error_m"] < 1e-3 and check["ours_gate_error_m"] < 1e-6
    assert abs(check["cost_rel_diff"]) < 1e-3
    assert check["max_position_diff_m"] < 1e-3
