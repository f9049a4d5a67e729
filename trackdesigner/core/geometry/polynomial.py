"""Polynomial building blocks on normalised time tau in [0, 1].

A segment of odd degree ``2k+1`` is fixed by its derivatives 0..k at both ends (the Hermite
form); the planner's variables are those end derivatives, so continuity and gate constraints
become shared or fixed variables instead of constraint rows.
"""

from __future__ import annotations

from functools import cache
from math import factorial

import numpy as np

from trackdesigner.core.geometry.types import FloatArray


def hermite_order(degree: int) -> int:
    """k such that degree == 2k + 1."""
    return (degree - 1) // 2


@cache
def endpoint_matrix(degree: int) -> FloatArray:
    """Matrix A, shape (degree+1, degree+1): ``A @ c`` = [p^(0..k)(0), p^(0..k)(1)] for the
    power-basis coefficients c of p on tau in [0, 1]."""
    k = hermite_order(degree)
    n = degree + 1
    a = np.zeros((n, n))
    for m in range(k + 1):
        a[m, m] = factorial(m)
        for j in range(m, n):
            a[k + 1 + m, j] = factorial(j) / factorial(j - m)
    a.setflags(write=False)
    return a


@cache
def hermite_to_power(degree: int) -> FloatArray:
    """Inverse of :func:`endpoint_matrix`: end derivatives -> power-basis coefficients."""
    m = np.linalg.inv(endpoint_matrix(degree)).astype(np.float64, copy=False)  # no copy
    m.setflags(write=False)
    return m


@cache
def power_cost_matrix(degree: int, order: int) -> FloatArray:
    """Q with ``c @ Q @ c = int_0^1 (d^order p / dtau^order)^2 dtau`` (the paper's eq. 6-7,
    generalised to any degree and derivative order)."""
    n = degree + 1
    q = np.zeros((n, n))
    for i in range(order, n):
        for j in range(order, n):
            fi = factorial(i) / factorial(i - order)
            fj = factorial(j) / factorial(j - order)
            q[i, j] = fi * fj / (i + j - 2 * order + 1)
    q.setflags(write=False)
    return q


@cache
def hermite_cost_matrix(degree: int, order: int) -> FloatArray:
    """The cost of :func:`power_cost_matrix` expressed in the end-derivative (Hermite) basis."""
    minv = hermite_to_power(degree)
    h = minv.T @ power_cost_matrix(degree, order) @ minv
    h = 0.5 * (h + h.T)
    h.setflags(write=False)
    return h
