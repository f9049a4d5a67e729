"""Rigid-body dynamics and RK4 integration: hover, free fall, drag, torques, ground, accuracy."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from trackdesigner.core.geometry.frames import euler_zyx_from_quat, rotmat_from_quat
from trackdesigner.core.vehicle.dynamics import (
    P_ALLOCATION,
    P_MIXER,
    POS,
    QUAT,
    RATE,
    ROTOR,
    STATE_SIZE,
    VEL,
    derivative,
    hover_state,
    pack_vehicle,
    resting_state,
    rk4_step,
)
from trackdesigner.core.vehicle.inner import (
    LOG_ROTOR_CMD,
    LOG_SIZE,
    InnerLoopGains,
    new_inner_state,
    pack_gains,
    run_inner,
)
from trackdesigner.core.vehicle.params import (
    CRAZYFLIE,
    GRAVITY_MPS2,
    RACER,
    ROTOR_YAW_SIGNS,
    Vehicle,
)

DT = 1e-3
NO_WIND = np.zeros(3)
PRESETS = (RACER, CRAZYFLIE)


def _simulate(x: np.ndarray, cmd: np.ndarray, params: np.ndarray, n: int, dt: float = DT,
              wind: np.ndarray = NO_WIND) -> np.ndarray:
    """States (n + 1, 17) under constant rotor commands."""
    out = np.empty((n + 1, STATE_SIZE))
    out[0] = x
    for i in range(n):
        x = rk4_step(x, cmd, wind, params, dt)
        out[i + 1] = x
    return out


def _no_drag(v: Vehicle) -> Vehicle:
    return replace(v, drag_coefficient_kg_m=0.0, linear_drag_coefficient_kg_s=0.0)


@pytest.mark.parametrize("vehicle", PRESETS, ids=lambda v: v.name)
def test_hover_speed_balances_weight_and_stays_put(vehicle: Vehicle) -> None:
    params = pack_vehicle(vehicle)
    x0 = hover_state(vehicle, (1.0, -2.0, 5.0), 0.7)
    w2 = x0[ROTOR:ROTOR + 4] ** 2
    wrench = vehicle.allocation_matrix @ w2
    np.testing.assert_allclose(wrench, [vehicle.weight_n, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(derivative(x0, x0[ROTOR:], NO_WIND, params), 0.0, atol=1e-12)
    traj = _simulate(x0, x0[ROTOR:].copy(), params, 2000)
    np.testing.assert_allclose(traj[-1], x0, atol=1e-9)


@pytest.mark.parametrize("vehicle", PRESETS, ids=lambda v: v.name)
def test_free_fall_without_drag_is_parabolic(vehicle: Vehicle) -> None:
    params = pack_vehicle(_no_drag(vehicle))
    z0 = 100.0
    traj = _simulate(resting_state(vehicle, (0.0, 0.0, z0)), np.zeros(4), params, 3000)
    t = np.arange(3001) * DT
    np.testing.assert_allclose(traj[:, POS + 2], z0 - 0.5 * GRAVITY_MPS2 * t**2, atol=1e-9)
    np.testing.assert_allclose(traj[:, VEL + 2], -GRAVITY_MPS2 * t, atol=1e-9)
    np.testing.assert_allclose(traj[:, POS:POS + 2], 0.0, atol=1e-12)


def test_quadratic_drag_free_fall_reaches_terminal_velocity() -> None:
    """m dv = -m g + c v^2 (falling): v(t) = -v_t tanh(g t / v_t), v_t = sqrt(m g / c)."""
    c, m = RACER.drag_coefficient_kg_m, RACER.mass_kg
    v_t = math.sqrt(m * GRAVITY_MPS2 / c)
    assert v_t == pytest.approx(9.9045, abs=1e-4)
    params = pack_vehicle(RACER)
    traj = _simulate(resting_state(RACER, (0.0, 0.0, 1000.0)), np.zeros(4), params, 8000)
    t = np.arange(8001) * DT
    np.testing.assert_allclose(traj[:, VEL + 2], -v_t * np.tanh(GRAVITY_MPS2 * t / v_t),
                               atol=1e-8)
    assert traj[-1, VEL + 2] == pytest.approx(-v_t, rel=1e-4)


def test_linear_drag_free_fall_reaches_terminal_velocity() -> None:
    """Crazyflie rotor drag m dv = -m g - k v: v(t) = -v_t (1 - exp(-k t / m)), v_t = m g / k."""
    k, m = CRAZYFLIE.linear_drag_coefficient_kg_s, CRAZYFLIE.mass_kg
    v_t = m * GRAVITY_MPS2 / k
    params = pack_vehicle(CRAZYFLIE)
    traj = _simulate(resting_state(CRAZYFLIE, (0.0, 0.0, 1000.0)), np.zeros(4), params, 5000)
    t = np.arange(5001) * DT
    np.testing.assert_allclose(traj[:, VEL + 2], -v_t * (1 - np.exp(-k * t / m)), atol=1e-8)


def test_drag_is_relative_to_the_wind() -> None:
    params = pack_vehicle(RACER)
    x = hover_state(RACER, (0.0, 0.0, 10.0))
    wind = np.array([3.0, -4.0, 0.0])  # |wind| = 5 m/s
    dx = derivative(x, x[ROTOR:], wind, params)
    c, m = RACER.drag_coefficient_kg_m, RACER.mass_kg
    np.testing.assert_allclose(dx[VEL:VEL + 3], c * 5.0 * wind / m, atol=1e-12)
    x[VEL:VEL + 3] = wind  # moving with the air: no drag
    np.testing.assert_allclose(derivative(x, x[ROTOR:], wind, params)[VEL:VEL + 3], 0, atol=1e-12)


@pytest.mark.parametrize("vehicle", PRESETS, ids=lambda v: v.name)
def test_torque_signs(vehicle: Vehicle) -> None:
    """Yaw-sign +1 rotors faster: +z; left rotors faster: +x (roll); front rotors: -y (nose up)."""
    params = pack_vehicle(vehicle)
    x = hover_state(vehicle, (0.0, 0.0, 10.0))
    w_h = vehicle.hover_rotor_speed_rad_s
    signs = np.array(ROTOR_YAW_SIGNS)
    pos = vehicle.rotor_positions_m
    for pattern, axis, sign in ((signs, 2, 1.0), (np.sign(pos[:, 1]), 0, 1.0),
                                (np.sign(pos[:, 0]), 1, -1.0)):
        x[ROTOR:ROTOR + 4] = w_h * np.sqrt(1.0 + 0.1 * pattern)  # same total thrust
        dx = derivative(x, x[ROTOR:], NO_WIND, params)
        assert sign * dx[RATE + axis] > 0
        others = [k for k in range(3) if k != axis]
        np.testing.assert_allclose(dx[RATE + np.array(others)], 0.0, atol=1e-9)
        np.testing.assert_allclose(dx[VEL:VEL + 3], 0.0, atol=1e-12)
    # the documented magnitude, with the spin-up reaction of the rotor inertia
    x[ROTOR:ROTOR + 4] = w_h
    cmd = w_h * np.sqrt(1.0 + 0.1 * signs)
    dx = derivative(x, cmd, NO_WIND, params)
    dw = (cmd - w_h) / vehicle.motor_time_constant_s
    expected = vehicle.rotor_inertia_kg_m2 * np.sum(signs * dw) / vehicle.inertia_kg_m2[2]
    assert dx[RATE + 2] == pytest.approx(expected, rel=1e-12)
    assert expected > 0


def test_motor_lag_is_first_order_and_clipped() -> None:
    params = pack_vehicle(RACER)
    x = hover_state(RACER, (0.0, 0.0, 50.0))
    w0, tau = RACER.hover_rotor_speed_rad_s, RACER.motor_time_constant_s
    cmd = np.array([1500.0, 1500.0, 1500.0, 1500.0])
    traj = _simulate(x, cmd, params, 100)
    t = np.arange(101) * DT
    np.testing.assert_allclose(traj[:, ROTOR], 1500.0 + (w0 - 1500.0) * np.exp(-t / tau),
                               rtol=1e-8)
    traj = _simulate(x, np.full(4, 1e5), params, 500)  # beyond max: approaches max, never over
    assert traj[:, ROTOR:].max() <= RACER.max_rotor_speed_rad_s
    assert traj[-1, ROTOR] == pytest.approx(RACER.max_rotor_speed_rad_s, rel=1e-5)
    traj = _simulate(x, np.full(4, -1e5), params, 500)
    assert traj[:, ROTOR:].min() >= RACER.min_rotor_speed_rad_s


def test_torque_free_tumble_keeps_unit_quaternion_momentum_and_energy() -> None:
    """Rotors off, no aero moment, no rotor inertia: |q| = 1, world angular momentum and
    rotational energy conserved over a 20 s tumble about all three axes."""
    v = replace(_no_drag(RACER), aero_moment_coefficient_nm_s2=(0.0, 0.0, 0.0),
                rotor_inertia_kg_m2=0.0)
    params = pack_vehicle(v)
    x = resting_state(v, (0.0, 0.0, 1e4))
    x[RATE:RATE + 3] = (5.0, -3.0, 8.0)
    J = np.array(v.inertia_kg_m2)

    def invariants(s: np.ndarray) -> tuple[np.ndarray, float]:
        w = s[RATE:RATE + 3]
        return rotmat_from_quat(s[QUAT:QUAT + 4]) @ (J * w), 0.5 * float(w @ (J * w))

    h0, e0 = invariants(x)
    norms = []
    for _ in range(20000):
        x = rk4_step(x, np.zeros(4), NO_WIND, params, DT)
        norms.append(np.linalg.norm(x[QUAT:QUAT + 4]))
    h1, e1 = invariants(x)
    np.testing.assert_allclose(norms, 1.0, atol=1e-14)
    np.testing.assert_allclose(h1, h0, rtol=1e-6, atol=1e-9)
    assert e1 == pytest.approx(e0, rel=1e-6)


def test_powered_tumble_keeps_unit_quaternion() -> None:
    params = pack_vehicle(RACER)
    x = hover_state(RACER, (0.0, 0.0, 1e4))
    x[RATE:RATE + 3] = (20.0, -10.0, 15.0)
    cmd = np.array([2200.0, 300.0, 1800.0, 900.0])
    for _ in range(10000):
        x = rk4_step(x, cmd, NO_WIND, params, DT)
        assert abs(np.linalg.norm(x[QUAT:QUAT + 4]) - 1.0) < 1e-14
    assert np.all(np.isfinite(x))


@pytest.mark.parametrize("vehicle", PRESETS, ids=lambda v: v.name)
def test_dropped_vehicle_stops_on_the_ground(vehicle: Vehicle) -> None:
    params = pack_vehicle(vehicle)
    x = resting_state(vehicle, (0.0, 0.0, 2.0))
    x[VEL:VEL + 3] = (3.0, -1.0, 0.0)
    x[RATE + 2] = 4.0
    traj = _simulate(x, np.zeros(4), params, 3000)
    assert traj[:, POS + 2].min() >= 0.0
    landed = traj[:, POS + 2] == 0.0
    first = int(np.argmax(landed))
    assert 0 < first < 1000 and landed[first:].all()
    assert np.all(traj[first:, VEL + 2] >= 0.0)
    np.testing.assert_allclose(traj[-1, VEL:VEL + 3], 0.0, atol=1e-6)  # friction stopped it
    np.testing.assert_allclose(traj[-1, RATE:RATE + 3], 0.0, atol=1e-6)


def test_vehicle_on_the_ground_takes_off_with_enough_thrust() -> None:
    params = pack_vehicle(RACER)
    x = resting_state(RACER, (0.0, 0.0, 0.0))
    traj = _simulate(x, np.full(4, 1.2 * RACER.hover_rotor_speed_rad_s), params, 1000)
    assert traj[-1, POS + 2] > 1.0


def test_pack_vehicle_stores_allocation_and_its_inverse() -> None:
    p = pack_vehicle(RACER)
    alloc = p[P_ALLOCATION:P_ALLOCATION + 16].reshape(4, 4)
    mixer = p[P_MIXER:P_MIXER + 16].reshape(4, 4)
    np.testing.assert_allclose(alloc, RACER.allocation_matrix)
    np.testing.assert_allclose(mixer @ alloc, np.eye(4), atol=1e-9)


def test_initial_states() -> None:
    x = hover_state(CRAZYFLIE, (1.0, 2.0, 3.0), 2.5)
    assert euler_zyx_from_quat(x[QUAT:QUAT + 4])[0] == pytest.approx(2.5)
    np.testing.assert_allclose(x[ROTOR:], CRAZYFLIE.hover_rotor_speed_rad_s)
    r = resting_state(CRAZYFLIE, (1.0, 2.0, 0.0))
    np.testing.assert_allclose(r[ROTOR:], CRAZYFLIE.min_rotor_speed_rad_s)
    np.testing.assert_allclose(r[VEL:VEL + 3], 0.0)


def _aggressive_commands(vehicle: Vehicle, n: int) -> np.ndarray:
    """Rotor commands (n, 4) of a closed-loop flight through fast-changing accelerations
    (up to 12 m/s^2, yaw swinging +-3 rad, rotors hitting both limits)."""
    frozen = InnerLoopGains(  # fixed here so retuning default_gains leaves this test alone
        rate_kp_per_s=(200.0, 200.0, 200.0), rate_ki_per_s2=(200.0, 200.0, 200.0),
        rate_kd=(2.5, 2.5, 1.0), rate_integral_limit_rad_s2=(50.0, 50.0, 25.0),
        attitude_kp_per_s=(25.0, 25.0, 25.0), attitude_kd=(0.1, 0.1, 0.0),
        max_rate_rad_s=vehicle.max_body_rates_rad_s, attitude_period_steps=2)
    params, gains = pack_vehicle(vehicle), pack_gains(frozen)
    x = hover_state(vehicle, (0.0, 0.0, 50.0))
    ctrl = new_inner_state()
    cmds = np.empty((n, 4))
    path, log, wind = np.empty((11, 3)), np.empty((10, LOG_SIZE)), np.zeros((10, 3))
    for k in range(n // 10):
        t = 10 * k * DT
        accel = np.array([12 * math.sin(2 * math.pi * 1.3 * t),
                          10 * math.cos(2 * math.pi * 0.9 * t),
                          6 * math.sin(2 * math.pi * 2.1 * t)])
        x = run_inner(x, ctrl, accel, 3 * math.sin(2 * math.pi * 0.7 * t), 3.0, 10, DT, params,
                      gains, wind, path, log)
        cmds[10 * k:10 * k + 10] = log[:, LOG_ROTOR_CMD:LOG_ROTOR_CMD + 4]
    return cmds


@pytest.mark.parametrize("vehicle", PRESETS, ids=lambda v: v.name)
def test_rk4_at_1khz_matches_finer_integrations(vehicle: Vehicle) -> None:
    """2 s of an aggressive manoeuvre (commands held over each 1 ms): RK4 at 1 kHz is within
    2e-6 m of RK4 at 10 kHz and of scipy's DOP853 at rtol 1e-12 (measured 1.15e-6 m for the
    racer, 2.4e-7 m for the crazyflie, with the commands of the full-attitude inner loop)."""
    params = pack_vehicle(vehicle)
    n = 2000
    cmds = _aggressive_commands(vehicle, n)
    assert cmds.min() == vehicle.min_rotor_speed_rad_s  # the rotors saturate both ways
    assert cmds.max() > 0.95 * vehicle.max_rotor_speed_rad_s
    x0 = hover_state(vehicle, (0.0, 0.0, 50.0))
    coarse, fine, ref = x0.copy(), x0.copy(), x0.copy()
    max_rate = 0.0
    for i in range(n):
        coarse = rk4_step(coarse, cmds[i], NO_WIND, params, DT)
        for _ in range(10):
            fine = rk4_step(fine, cmds[i], NO_WIND, params, DT / 10)
        sol = solve_ivp(lambda _t, y, c=cmds[i]: derivative(y, c, NO_WIND, params), (0.0, DT),
                        ref, method="DOP853", rtol=1e-12, atol=1e-12)
        ref = sol.y[:, -1]
        ref[QUAT:QUAT + 4] /= np.linalg.norm(ref[QUAT:QUAT + 4])
        max_rate = max(max_rate, float(np.abs(coarse[RATE:RATE + 3]).max()))
    assert max_rate > 8.0  # aggressive: body rates near the 10 rad/s limit
    assert np.linalg.norm(coarse[:3] - x0[:3]) > 0.5
    assert np.linalg.norm(coarse[:3] - fine[:3]) < 2e-6
    assert np.linalg.norm(coarse[:3] - ref[:3]) < 2e-6
    assert np.linalg.norm(fine[:3] - ref[:3]) < 1e-9
