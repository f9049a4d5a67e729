"""Shared fixtures: one BLAS thread (tiny matrices; spinning threads only slow them)."""

from __future__ import annotations

from trackdesigner.cli import limit_blas_threads

limit_blas_threads()
