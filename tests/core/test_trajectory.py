"""Trajectory evaluation: derivatives, shapes, clamping, arc length."""

from __future__ import annotations

import numpy as np
import pytest

from trackdesigner.core.planning.trajectory import SNAP, Trajectory, arc_length_m


def random_trajectory(seed: int = 0, degree: int = 7, segments: int = 4) -> Trajectory:
    rng = np.random.default_rng(seed)
    T = rng.uniform(0.5, 2.0, segments)
    return Trajectory(T, rng.normal(size=(segments, 3, degree + 1)), np.cumsum(T))


def test_derivatives_match_finite_differences() -> None:
    traj = random_trajectory()
    t = np.linspace(0.1, traj.duration_s - 0.1, 37)
    h = 1e-5
    derivs = traj.evaluate_up_to(t, SNAP)
    for k in range(1, SNAP + 1):
        fd = (traj.evaluate(t + h, k - 1) - traj.evaluate(t - h, k - 1)) / (2 * h)
        # Away from the (discontinuous) junctions only.
        inner = np.min(np.abs(t[:, None] - traj.segment_start_times_s[None, 1:]), axis=1) > 2 * h
        assert np.allclose(fd[inner], derivs[k][inner], rtol=1e-5, atol=1e-5)


def test_shapes_and_scalar_times() -> None:
    traj = random_trajectory()
    assert traj.evaluate(0.3).shape == (3,)
    assert traj.evaluate(np.zeros((4, 5))).shape == (4, 5, 3)
    assert traj.evaluate_up_to(np.zeros(7), 3).shape == (4, 7, 3)
    psi, rate = traj.yaw(np.zeros(6))
    assert psi.shape == rate.shape == (6,)


def test_times_outside_are_clamped_to_the_ends() -> None:
    traj = random_trajectory()
    assert np.allclose(traj.evaluate(-5.0), traj.evaluate(0.0))
    assert np.allclose(traj.evaluate(traj.duration_s + 3), traj.evaluate(traj.duration_s))


def test_order_out_of_range_is_refused() -> None:
    with pytest.raises(ValueError):
        random_trajectory(degree=5).evaluate(0.0, 6)


def test_arc_length_of_a_straight_line() -> None:
    coef = np.zeros((2, 3, 6))
    coef[:, 0, 1] = 3.0  # x = 3 t on both segments (local time), offset by the first's end
    coef[1, 0, 0] = 6.0
    traj = Trajectory(np.array([2.0, 1.0]), coef, np.array([0.0, 2.0, 3.0]))
    assert arc_length_m(traj) == pytest.approx(9.0, rel=1e-12)


def test_malformed_trajectories_are_refused() -> None:
    with pytest.raises(ValueError):
        Trajectory(np.array([1.0, -1.0]), np.zeros((2, 3, 6)), np.zeros(2))
    with pytest.raises(ValueError):
        Trajectory(np.array([1.0]), np.zeros((2, 3, 6)), np.zeros(2))
