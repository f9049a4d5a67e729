"""Physics benchmarks: simulated steps per second of the compiled dynamics and inner loops.

Usage: ``python benchmarks/bench_physics.py [--vehicle racer|crazyflie|cf2x|cf21B_500] [--quick]
[--json]``.

Measured (``time.perf_counter``; compilation and a warm-up run excluded; median over several
runs; one core: the process is pinned to CPU 0 where ``os.sched_setaffinity`` exists, and
nothing here is multi-threaded):

a. ``rk4_step`` alone, called from a compiled loop (the integrator's own cost: 4 derivative
   evaluations, renormalisation, clipping, ground check) - target 200,000 steps/s;
b. ``rk4_step`` called from a Python loop, for information (adds the Python -> numba call);
c. ``run_inner`` (attitude loop, rate PID, mixer, RK4; path recorded) in calls of 10 steps
   (a 100 Hz outer loop at 1 kHz physics) - target 100,000 steps/s;
d. the same with the per-step log, and in calls of 1000 steps, for information.

The flown manoeuvre is a slow circle-like acceleration command so the loops do real work
(tilts of ~20 deg, all rotors changing). ``--quick`` cuts the repetitions (smoke test).
"""

from __future__ import annotations

import json
import math
import platform
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import numba
import numpy as np
from common import start  # benchmarks/common.py
from numba import njit

from trackdesigner.core.vehicle.dynamics import ROTOR, hover_state, pack_vehicle, rk4_step
from trackdesigner.core.vehicle.inner import (
    LOG_SIZE,
    default_gains,
    new_inner_state,
    pack_gains,
    run_inner,
)
from trackdesigner.core.vehicle.params import get_vehicle

DT_S = 1e-3
TARGETS = {"rk4_compiled": 200_000.0, "inner_10": 100_000.0}


@njit(cache=True)
def _rk4_loop(x: np.ndarray, cmd: np.ndarray, wind: np.ndarray, params: np.ndarray,
              dt_s: float, n: int) -> np.ndarray:
    """``n`` rk4_step calls under slowly varying rotor commands (compiled driver)."""
    c = cmd.copy()
    for i in range(n):
        for j in range(4):
            c[j] = cmd[j] * (1.0 + 0.05 * math.sin(0.01 * i + j))
        x = rk4_step(x, c, wind, params, dt_s)
    return x


def _median_rate(fn: Callable[[], int], reps: int) -> tuple[float, list[float]]:
    """Median steps/s of ``fn`` (returns the number of steps it took) over ``reps`` runs."""
    fn()  # warm-up (and compilation, if any)
    rates = []
    for _ in range(reps):
        t0 = time.perf_counter()
        n = fn()
        rates.append(n / (time.perf_counter() - t0))
    return statistics.median(rates), rates


def run(vehicle_name: str, quick: bool) -> list[dict[str, Any]]:
    vehicle = get_vehicle(vehicle_name)
    params, gains = pack_vehicle(vehicle), pack_gains(default_gains(vehicle))
    x0 = hover_state(vehicle, (0.0, 0.0, 50.0))
    cmd = x0[ROTOR:ROTOR + 4].copy()
    wind3 = np.zeros(3)
    n_total = 20_000 if quick else 200_000
    reps = 3 if quick else 7
    cases: list[dict[str, Any]] = []

    def rk4_compiled() -> int:
        _rk4_loop(x0, cmd, wind3, params, DT_S, n_total)
        return n_total

    def rk4_python() -> int:
        x = x0
        n = n_total // 4
        for _ in range(n):
            x = rk4_step(x, cmd, wind3, params, DT_S)
        return n

    def inner(chunk: int, log: bool) -> Callable[[], int]:
        wind = np.zeros((chunk, 3))
        path = np.empty((chunk + 1, 3))
        log_out = np.empty((chunk if log else 0, LOG_SIZE))
        n_calls = n_total // chunk

        def fn() -> int:
            x, ctrl = x0, new_inner_state()
            for k in range(n_calls):
                t = k * chunk * DT_S
                accel = np.array([3.0 * math.cos(t), 3.0 * math.sin(t), 0.0])
                x = run_inner(x, ctrl, accel, 0.0, 0.0, chunk, DT_S, params, gains, wind, path,
                              log_out)
            return n_calls * chunk

        return fn

    for key, label, fn in (
            ("rk4_compiled", "rk4_step, compiled loop", rk4_compiled),
            ("rk4_python", "rk4_step, Python loop (info)", rk4_python),
            ("inner_10", "run_inner, 10 steps/call", inner(10, False)),
            ("inner_10_log", "run_inner, 10 steps/call, logged (info)", inner(10, True)),
            ("inner_1000", "run_inner, 1000 steps/call (info)", inner(1000, False))):
        median, rates = _median_rate(fn, reps)
        target = TARGETS.get(key)
        cases.append({"key": key, "label": label, "steps_per_s": median,
                      "us_per_step": 1e6 / median, "runs": rates, "target_steps_per_s": target,
                      "passed": None if target is None else median >= target})
    return cases


def main(argv: list[str] | None = None) -> int:
    args, pinned = start(__doc__, "few repetitions (smoke test)", argv, lambda ap: ap.add_argument(
        "--vehicle", default="racer", choices=("racer", "crazyflie", "cf2x", "cf21B_500")))
    cases = run(args.vehicle, args.quick)
    env = {"python": platform.python_version(), "numpy": np.__version__,
           "numba": numba.__version__, "pinned_cpu": 0 if pinned else None,
           "vehicle": args.vehicle, "dt_s": DT_S, "quick": args.quick}
    if args.json:
        print(json.dumps({"environment": env, "cases": {c["key"]: c for c in cases}}, indent=2))
        return 0
    print(f"trackdesigner physics benchmarks - medians, {args.vehicle}, dt {DT_S * 1e3:g} ms, "
          f"python {env['python']}, numba {env['numba']}, "
          + ("pinned to CPU 0" if pinned else "NOT pinned")
          + (", QUICK run" if args.quick else ""))
    width = max(len(c["label"]) for c in cases)
    print(f"{'case':<{width}} | {'steps/s':>11} | {'us/step':>7} | {'target':>9} | pass/fail")
    print("-" * (width + 50))
    for c in cases:
        target = "-" if c["target_steps_per_s"] is None else f"{c['target_steps_per_s']:,.0f}"
        verdict = {None: "info", True: "pass", False: "FAIL"}[c["passed"]]
        print(f"{c['label']:<{width}} | {c['steps_per_s']:>11,.0f} | {c['us_per_step']:>7.2f} | "
              f"{target:>9} | {verdict}")
    failed = [c["label"] for c in cases if c["passed"] is False]
    print(f"\n{len(failed)} target(s) missed" + (": " + "; ".join(failed) if failed else "."))
    return 0


if __name__ == "__main__":
    sys.exit(main())
