"""The flat model and the LQR."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from trackdesigner.core.control.base import ControlLimits, Reference
from trackdesigner.core.control.flat_model import dlqr, flat_model, limit_input
from trackdesigner.core.control.lqr import PAPER_Q, PAPER_R, LQRController
from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.vehicle.params import GRAVITY_MPS2, get_vehicle


def test_flat_model_matches_the_matrix_exponential() -> None:
    dt = 0.02
    A, B = flat_model(dt)
    Ac = np.zeros((11, 11))
    Ac[0:3, 3:6] = np.eye(3)
    Ac[3:6, 7:10] = np.eye(3)
    Ac[6, 10] = 1.0
    E = scipy.linalg.expm(Ac * dt)
    assert np.allclose(A, E[:7, :7]) and np.allclose(B, E[:7, 7:])


def test_dlqr_stabilises_and_satisfies_riccati() -> None:
    A, B = flat_model(0.02)
    Q, R = np.diag(PAPER_Q), np.diag(PAPER_R)
    K, P = dlqr(A, B, Q, R)
    assert np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1.0
    residual = A.T @ P @ A - P - A.T @ P @ B @ K + Q
    assert np.abs(residual).max() < 1e-8 * np.abs(P).max()


def _ref(p: list[float], v: list[float], a: list[float], yaw: float = 0.0) -> Reference:
    return Reference(np.array(p, float), np.array(v, float), np.array(a, float), yaw, 0.0)


def test_on_the_reference_the_command_is_the_feed_forward_plus_drag() -> None:
    racer = get_vehicle("racer")
    lqr = LQRController(racer)
    ref = _ref([1, 2, 3], [5, 0, 0], [0, 1, 0.5], 0.3)
    out = lqr.control(ref.state, ref)
    drag = racer.drag_coefficient_kg_m * 5.0 * 5.0 / racer.mass_kg
    assert np.allclose(out.accel_des_mps2, [drag, 1.0, 0.5])
    plain = LQRController(racer, drag_compensation=False).control(ref.state, ref)
    assert np.allclose(plain.accel_des_mps2, [0.0, 1.0, 0.5])


def test_errors_pull_back_and_yaw_wraps() -> None:
    lqr = LQRController(get_vehicle("racer"), drag_compensation=False)
    ref = _ref([0, 0, 2], [0, 0, 0], [0, 0, 0], np.pi - 0.05)
    state = ref.state.copy()
    state[0] += 0.5  # ahead in x -> accelerate back along -x
    state[6] = -np.pi + 0.05  # 0.1 rad past the reference across the wrap
    out = lqr.control(state, ref)
    assert out.accel_des_mps2[0] < 0
    assert out.yaw_rate_ff_rad_s < 0 and abs(out.yaw_rate_ff_rad_s) < 1.0


def test_input_limits_hold_tilt_thrust_and_yaw_rate() -> None:
    lim = ControlLimits(max_thrust_mps2=30.0, max_tilt_rad=np.radians(45), max_yaw_rate_rad_s=3.0)
    u = limit_input(np.array([100.0, -50.0, 5.0, 10.0]), lim)
    f = u[:3] + np.array([0, 0, GRAVITY_MPS2])
    assert np.arctan2(np.hypot(f[0], f[1]), f[2]) <= np.radians(45) + 1e-12
    assert np.linalg.norm(f) <= 30.0 + 1e-12 and u[3] == 3.0
    free_fall = limit_input(np.array([3.0, 0.0, -50.0, 0.0]), lim)
    assert np.all(np.isfinite(free_fall)) and free_fall[2] == pytest.approx(-GRAVITY_MPS2)


def test_input_limits_without_a_tilt_limit_keep_any_direction() -> None:
    """No tilt limit: the specific thrust is kept in the ball |f| <= max thrust in every
    direction, downward (inverted) included; its vertical part first, as with the cone."""
    lim = ControlLimits(max_thrust_mps2=30.0, max_tilt_rad=np.pi, max_yaw_rate_rad_s=3.0)
    g = np.array([0.0, 0.0, GRAVITY_MPS2])
    inside = np.array([5.0, -3.0, -2.0 * GRAVITY_MPS2, 0.5])  # f = (5, -3, -9.81): inverted
    np.testing.assert_allclose(limit_input(inside, lim), inside)
    f = limit_input(np.array([0.0, 0.0, -60.0, 0.0]), lim)[:3] + g
    np.testing.assert_allclose(f, [0.0, 0.0, -30.0])  # straight down at the max, not clipped
    f = limit_input(np.array([40.0, 0.0, -25.0, 0.0]), lim)[:3] + g  # f_z -15.2 kept first
    assert f[2] == pytest.approx(-25.0 + GRAVITY_MPS2)
    assert np.linalg.norm(f) == pytest.approx(30.0) and f[0] > 0
    rng = np.random.default_rng(5)
    for u in rng.uniform(-80.0, 80.0, size=(200, 4)):
        f = limit_input(u, lim)[:3] + g
        assert np.linalg.norm(f) <= 30.0 + 1e-9 and np.all(np.isfinite(f))
    # a limit past 90 deg (here 120): the ball, then onto the cone
    lim120 = ControlLimits(max_thrust_mps2=30.0, max_tilt_rad=np.radians(120.0),
                           max_yaw_rate_rad_s=3.0)
    f = limit_input(np.array([0.0, 0.0, -60.0, 0.0]), lim120)[:3] + g
    assert np.arctan2(np.hypot(f[0], f[1]), f[2]) == pytest.approx(np.radians(120.0))
    assert np.linalg.norm(f) == pytest.approx(30.0)


def test_bad_settings_are_refused() -> None:
    with pytest.raises(InvalidOptionError):
        LQRController(get_vehicle("racer"), rate_hz=0.0)
    with pytest.raises(InvalidOptionError):
        LQRController(get_vehicle("racer"), R=(0.1, 0.1, 0.1, 0.0))


@pytest.mark.parametrize("tilt", [0.6, 0.5 * np.pi, 2.0, np.pi])
def test_the_compiled_input_limit_is_limit_input(tilt: float) -> None:
    """The LQR's compiled law projects exactly as flat_model.limit_input (cone, ball, and a
    tilt limit beyond 90 deg), for commands inside and far outside the limits."""
    from trackdesigner.core.control.lqr import _limit_input_into

    limits = ControlLimits(30.0, tilt, 3.0)
    rng = np.random.default_rng(4)
    for _ in range(300):
        u = rng.normal(scale=rng.choice([2.0, 20.0, 80.0]), size=4)
        want = limit_input(u, limits)
        got = u.copy()
        _limit_input_into(got, limits.max_thrust_mps2, limits.max_tilt_rad,
                          limits.max_yaw_rate_rad_s)
        assert np.allclose(got, want, atol=1e-12), (u, got, want)


def test_the_compiled_law_is_the_paper_law() -> None:
    """u = u_ref - K (x - x_ref) with the drag at the reference velocity added and its rate
    in the jerk, yaw error wrapped: against the same formulas in numpy."""
    from trackdesigner.core.control.flat_model import drag_accel, drag_accel_rate, wrap_angle

    racer = get_vehicle("racer")
    lqr = LQRController(racer, disturbance_observer=False)
    rng = np.random.default_rng(2)
    for _ in range(50):
        ref = Reference(rng.normal(size=3), rng.normal(scale=5, size=3), rng.normal(size=3),
                        float(rng.uniform(-3, 3)), float(rng.normal()), rng.normal(size=3))
        state = ref.state + rng.normal(scale=0.3, size=7)
        err = state - ref.state
        err[6] = wrap_angle(err[6])
        u = np.concatenate([ref.accel_mps2, [ref.yaw_rate_rad_s]]) - lqr.K @ err
        u[:3] -= drag_accel(racer, ref.velocity_mps)
        want = limit_input(u, lqr.limits)
        jerk = ref.jerk_mps3 - drag_accel_rate(racer, ref.velocity_mps, ref.accel_mps2)
        out = lqr.control(state, ref)
        assert np.allclose(out.accel_des_mps2, want[:3], atol=1e-10)
        assert out.yaw_rate_ff_rad_s == pytest.approx(want[3], abs=1e-10)
        assert np.allclose(out.jerk_ff_mps3, jerk, atol=1e-10)
