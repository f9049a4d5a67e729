"""trackdesigner: drone-racing track design, minimum-snap planning and flat-model control."""

from . import _numba_cache

_numba_cache.configure()

__version__ = "0.1.0"
