"""Smoke test of ``benchmarks/bench_planner.py``: it runs, and reports every case.

Timings are not asserted (a busy test machine says nothing about the code's speed); only that
every case is present with a positive finite median and that the solves took the expected path.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_planner.py"

EXACT_CASES = ("exact_zero_kept", "exact_zero_cold", "exact_forward_kept", "exact_forward_cold",
               "scaling_10", "scaling_100", "scaling_1000")
OPENING_CASES = ("opening_cold", "opening_warm")
OTHER_CASES = ("timeopt_lap", "timeopt_alpha", "limits_racer", "sampling_10k")
TARGETED = ("exact_zero_kept", "exact_zero_cold", "opening_cold", "opening_warm", "timeopt_lap",
            "scaling_1000", "sampling_10k")


@pytest.fixture(scope="module")
def report() -> dict[str, Any]:
    proc = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--json"],
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_every_case_has_a_positive_finite_median(report: dict[str, Any]) -> None:
    cases = report["cases"]
    assert set(cases) == set(EXACT_CASES + OPENING_CASES + OTHER_CASES)
    for key, case in cases.items():
        m = case["median_ms"]
        assert isinstance(m, float) and math.isfinite(m) and m > 0, (key, m)


def test_methods(report: dict[str, Any]) -> None:
    cases = report["cases"]
    for key in EXACT_CASES:
        assert cases[key]["method"] == "banded", key
    for key in OPENING_CASES:
        assert cases[key]["method"] in ("banded", "osqp", "active-set"), key


def test_targets_and_extras_are_reported(report: dict[str, Any]) -> None:
    cases = report["cases"]
    for key in TARGETED:
        assert cases[key]["target_ms"] > 0, key
        assert isinstance(cases[key]["passed"], bool), key
    for key in ("timeopt_lap", "timeopt_alpha"):
        assert cases[key]["iterations"] >= 1 and cases[key]["converged"] is True, key
    limits = cases["limits_racer"]
    assert limits["target_ms"] is None and limits["passed"] is None
    assert limits["iterations"] >= 1 and limits["converged"] is True
    assert 0 < limits["lap_time_s"] <= limits["constant_lap_time_s"]
    for n in (10, 100, 1000):
        case = cases[f"scaling_{n}"]
        assert case["n_gates"] == n and case["us_per_gate"] > 0 and case["cold_ms"] > 0
    assert report["environment"]["quick"] is True
