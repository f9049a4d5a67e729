"""Whether the simulator's compiled kernels are cached, and a notice while they compile.

The first flight on a machine compiles the numba kernels of the dynamics, inner loops,
flatness map and referee (several seconds) and caches them in the user's cache folder
(:mod:`trackdesigner._numba_cache`); later runs load them. Nothing here compiles on its own
but :func:`warm_up`, which a command calls before a flight's clock starts.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, TextIO

if TYPE_CHECKING:
    from trackdesigner.app.flight import Plan

FIRST_COMPILE_S = "10-80"  # measured: 10 s on an idle 2-core machine, 42-80 s on a busy one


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


WARM_UP_FLIGHT_S = 0.3  # the throwaway flight: the LQR's first period and a compiled batch


@dataclass(frozen=True)
class StartUp:
    """The one-off cost before a flight's clock starts (:func:`warm_up`).

    Attributes:
        startup_s: Wall time of the whole warm-up, s: loading (or compiling) the simulator's
            kernels and their first calls.
        compile_s: The part of it spent compiling kernels not in the cache, s (0 when every
            kernel was cached).
        compiled: The kernels compiled, in order (module.function).
    """

    startup_s: float
    compile_s: float
    compiled: tuple[str, ...]


class _CompileWatch:
    """A numba event listener on ``numba:compile`` (fired on a cache miss only): the time
    spent in the outermost compiles and every kernel's name as it starts."""

    def __init__(self, on_compile: Callable[[str], object] | None) -> None:
        self.on_compile = on_compile
        self.depth = 0
        self.t0 = 0.0
        self.total_s = 0.0
        self.names: list[str] = []

    def on_start(self, event: Any) -> None:
        if self.depth == 0:
            self.t0 = time.perf_counter()
        self.depth += 1
        fn = getattr(event.data.get("dispatcher"), "py_func", None)
        module = str(getattr(fn, "__module__", ""))
        if not module.startswith("trackdesigner."):  # numba's own overloads: not news
            return
        name = f"{module.rsplit('.', 1)[-1]}.{getattr(fn, '__name__', '?')}"
        self.names.append(name)
        if self.on_compile is not None:
            self.on_compile(name)

    def on_end(self, event: Any) -> None:
        self.depth = max(0, self.depth - 1)
        if self.depth == 0:
            self.total_s += time.perf_counter() - self.t0

    def listener(self) -> Any:
        from numba.core import event as ev

        watch = self

        class Listener(ev.Listener):
            def on_start(self, event: Any) -> None:
                watch.on_start(event)

            def on_end(self, event: Any) -> None:
                watch.on_end(event)

        return Listener()


def warm_up(plan: Plan, *, log_flight: bool = True,
            on_compile: Callable[[str], object] | None = None) -> StartUp:
    """Fly ``plan`` for ``WARM_UP_FLIGHT_S`` in a throwaway simulation (its own controller
    and generator: the real flight is unchanged), so that the flight after it calls kernels
    already loaded or compiled: its wall time, real-time factor and controller solve times
    are the flight's alone. ``on_compile(name)`` is told each kernel as its compile starts."""
    from numba.core import event as ev

    from trackdesigner.app.flight import new_simulation

    watch = _CompileWatch(on_compile)
    t0 = time.perf_counter()
    with ev.install_listener("numba:compile", watch.listener()):
        short = replace(plan, spec=replace(plan.spec, duration_s=WARM_UP_FLIGHT_S))
        new_simulation(short, log_flight=log_flight).run()
        if plan.spec.ilc:
            import scipy.signal  # noqa: F401 - the learning's filter, loaded at the first lap
    return StartUp(time.perf_counter() - t0, watch.total_s, tuple(watch.names))
