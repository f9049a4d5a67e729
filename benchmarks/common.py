"""What every benchmark does first: its command line (``--quick``, ``--json`` and its own
options), one BLAS thread, and the process pinned to one core where
``os.sched_setaffinity`` exists (the figures are for one core): the first of the CPUs it may
use, CPU 0 unless started under e.g. ``taskset -c 1`` (two benchmarks side by side)."""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable, Sequence

from trackdesigner._blas import limit_blas_threads


def start(doc: str | None, quick_help: str, argv: Sequence[str] | None = None,
          options: Callable[[argparse.ArgumentParser], None] | None = None,
          json_output: bool = True) -> tuple[argparse.Namespace, bool]:
    """Parse the benchmark's arguments (its docstring's first line is the description), limit
    BLAS, pin to one core; the arguments and whether the process is pinned."""
    parser = argparse.ArgumentParser(description=(doc or "").splitlines()[0])
    if options is not None:
        options(parser)
    parser.add_argument("--quick", action="store_true", help=quick_help)
    if json_output:
        parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    limit_blas_threads()
    pinned = hasattr(os, "sched_setaffinity")
    if pinned:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    return args, pinned
