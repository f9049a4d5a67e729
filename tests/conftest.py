"""Shared set-up: one BLAS thread (tiny matrices; spinning threads only slow them), and no
hypothesis deadline (a wall-clock limit per example fails on a busy CI machine, e.g. while
numba compiles; tests never assert timings)."""

from __future__ import annotations

from hypothesis import settings

from trackdesigner._blas import limit_blas_threads

limit_blas_threads()
settings.register_profile("trackdesigner", deadline=None)
settings.load_profile("trackdesigner")
