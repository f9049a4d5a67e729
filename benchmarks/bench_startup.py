"""Start-up of the ``trackdesigner`` command: ``--help``, a warm and a cold short simulation.

Each case runs the installed command as a new process (as a user types it), pinned to one core,
and reports the median wall time. "Cold" starts with an empty numba cache (a fresh
``NUMBA_CACHE_DIR``), so the simulator's kernels compile; "warm" finds them cached.

    python benchmarks/bench_startup.py [--quick] [--json] [--command PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from common import start

SHORT_FLIGHT = ["simulate", "--duration", "0.1"]


def _options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--command", default=shutil.which("trackdesigner") or "trackdesigner",
                   help="the trackdesigner executable to time (default: the one on PATH)")


def timed(command: list[str], env: dict[str, str]) -> float:
    """Wall seconds of one run of ``command`` (which must exit 0)."""
    t0 = time.perf_counter()
    proc = subprocess.run(command, env=env, capture_output=True, text=True, check=False,
                          cwd=tempfile.gettempdir(), timeout=600)
    elapsed = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(command)} exited {proc.returncode}: {proc.stderr[-500:]}")
    return elapsed


def main(argv: list[str] | None = None) -> int:
    args, pinned = start(__doc__, "one run of each case", argv, _options)
    repeats = 1 if args.quick else 5
    exe = [args.command]
    cache = Path(tempfile.mkdtemp(prefix="td-numba-"))
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    try:
        cold = timed(exe + SHORT_FLIGHT, env)  # empty cache: compiles and fills it
        cases: dict[str, Any] = {
            "cold_simulate_0.1s": {"median_s": cold, "runs": 1},
            "warm_simulate_0.1s": {"median_s": statistics.median(
                timed(exe + SHORT_FLIGHT, env) for _ in range(repeats)), "runs": repeats},
            "help": {"median_s": statistics.median(
                timed([*exe, "--help"], env) for _ in range(repeats)), "runs": repeats},
        }
        nbi = sorted(p.name for p in cache.rglob("*.nbi"))
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    report = {"pinned_one_core": pinned, "python": sys.version.split()[0], "cases": cases,
              "cached_kernels": len(nbi)}
    if args.json:
        print(json.dumps(report))
    else:
        print(f"{'case':<22} {'median':>9}  runs   (one core: {pinned})")
        for key, case in cases.items():
            print(f"{key:<22} {case['median_s']:>8.2f} s  {case['runs']}")
        print(f"kernels cached by the cold run: {len(nbi)} index files")
    return 0


if __name__ == "__main__":
    sys.exit(main())
