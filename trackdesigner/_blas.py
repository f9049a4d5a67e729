"""One BLAS thread for the process: the command line, the tests and the benchmarks call
:func:`limit_blas_threads` first."""

from __future__ import annotations


def limit_blas_threads() -> None:
    """One BLAS thread: every matrix here is small, and OpenBLAS's spinning threads made the
    banded solves 100x slower on a busy 2-core machine."""
    import scipy.linalg  # noqa: F401  (loads SciPy's own OpenBLAS so the limit reaches it)
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
