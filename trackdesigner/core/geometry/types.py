"""Types shared by every module: ``FloatArray`` (a float64 numpy array of any shape) and the
fixed-length tuples ``Vec3`` and ``Quat`` with their checked constructors."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

Vec3 = tuple[float, float, float]
"""Three floats: a point or vector (m, m/s, ... as named)."""
Quat = tuple[float, float, float, float]
"""A quaternion, scalar first (w, x, y, z)."""


def vec3(values: Iterable[float]) -> Vec3:
    """``values`` as exactly three floats (ValueError naming the count otherwise)."""
    v = tuple(float(x) for x in values)
    if len(v) != 3:
        raise ValueError(f"expected 3 numbers, got {len(v)}")
    return v[0], v[1], v[2]


def quat4(values: Iterable[float]) -> Quat:
    """``values`` as exactly four floats (ValueError naming the count otherwise)."""
    q = tuple(float(x) for x in values)
    if len(q) != 4:
        raise ValueError(f"expected 4 numbers, got {len(q)}")
    return q[0], q[1], q[2], q[3]
