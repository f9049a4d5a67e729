"""Whether the simulator's compiled kernels are cached, and a notice while they compile.

The first flight on a machine compiles the numba kernels of the dynamics, inner loops,
flatness map and referee (several seconds) and caches them in the user's cache folder
(:mod:`trackdesigner._numba_cache`); later runs load them. Nothing here compiles on its own.
"""

from __future__ import annotations

import sys
from typing import Any, TextIO

FIRST_COMPILE_S = "10-40"  # measured: 10 s on an idle 2-core machine, 45 s on a busy one


def kernels() -> list[Any]:
    """The numba dispatchers a flight calls from Python (each compiles what it calls): the
    inner loops with the physics, and the referee."""
    from trackdesigner.core.sim import referee as race
    from trackdesigner.core.vehicle import inner

    return [inner.run_inner, race._advance]


def kernels_cached() -> bool:
    """True when every kernel already has a compiled entry in the cache for these sources
    (an index whose source stamp matches), so the first flight will not compile."""
    try:
        for kernel in kernels():
            if kernel.overloads:  # compiled in this process already
                continue
            index = kernel._cache._cache_file._load_index()  # {} if missing or stale
            if not index:
                return False
    except Exception:  # numba's cache internals changed: assume a compile may come
        return False
    return True


def notice_if_compiling(*, quiet: bool = False, stream: TextIO | None = None) -> bool:
    """Print a one-line notice when the first flight is going to compile the simulator;
    returns whether it will."""
    cold = not kernels_cached()
    if cold and not quiet:
        out = stream if stream is not None else sys.stderr
        print(f"compiling the simulator (first run only, ~{FIRST_COMPILE_S} s) ...", file=out,
              flush=True)
    return cold
