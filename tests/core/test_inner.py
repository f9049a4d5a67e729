"""Inner loops: mixer, rate and attitude steps, flatness inversion in closed loop."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from trackdesigner.core.geometry.frames import (
    euler_zyx_from_quat,
    quat_from_euler_zyx,
    rotmat_from_quat,
)
from trackdesigner.core.vehicle.dynamics import (
    QUAT,
    RATE,
    ROTOR,
    STATE_SIZE,
    TILT_SETPOINT_FRACTION,
    VEL,
    hover_state,
    pack_vehicle,
)
from trackdesigner.core.vehicle.inner import (
    C_STEP,
    LOG_COLUMNS,
    LOG_PITCH_SP,
    LOG_RATE_SP,
    LOG_ROLL_SP,
    LOG_ROTOR_CMD,
    LOG_SATURATED,
    LOG_SIZE,
    LOG_THRUST,
    LOG_TILT_SP,
    InnerLoopGains,
    acceleration_lag_s,
    attitude_control,
    default_gains,
    mix,
    new_inner_state,
    pack_gains,
    rate_control,
    run_attitude,
    run_inner,
    run_rates,
)
from trackdesigner.core.vehicle.params import (
    CF21B_500,
    CRAZYFLIE,
    GRAVITY_MPS2,
    RACER,
    Vehicle,
)

DT = 1e-3
PRESETS = (RACER, CRAZYFLIE)
NO_LOG = np.zeros((0, LOG_SIZE))


def _setup(vehicle: Vehicle) -> tuple[np.ndarray, np.ndarray]:
    return pack_vehicle(vehicle), pack_gains(default_gains(vehicle))


def _euler_rpy(x: np.ndarray) -> np.ndarray:
    yaw, pitch, roll = euler_zyx_from_quat(x[QUAT:QUAT + 4])
    return np.array([roll, pitch, yaw])


def _fly(run, x: np.ndarray, n: int, *args) -> np.ndarray:  # type: ignore[no-untyped-def]
    """States (n + 1, 17) of ``run(x, ctrl, *args, 1, ...)`` stepped one step at a time."""
    params, gains, ctrl = args[-2], args[-1], new_inner_state()
    out = np.empty((n + 1, x.size))
    out[0] = x
    wind, path = np.zeros((1, 3)), np.empty((2, 3))
    for i in range(n):
        x = run(x, ctrl, *args[:-2], 1, DT, params, gains, wind, path, NO_LOG)
        out[i + 1] = x
    return out


def _step_metrics(y: np.ndarray, target: float) -> tuple[float, float]:
    """(overshoot fraction, 2% settling time s) of a response y (from 0) to ``target``."""
    frac = y / target
    outside = np.nonzero(np.abs(frac - 1.0) > 0.02)[0]
    settle = (outside[-1] + 1) * DT if outside.size else 0.0
    return max(0.0, float(frac.max()) - 1.0), settle


# --- mixer -------------------------------------------------------------------------------------
@pytest.mark.parametrize("vehicle", PRESETS, ids=lambda v: v.name)
def test_mixer_round_trip(vehicle: Vehicle) -> None:
    params = pack_vehicle(vehicle)
    rng = np.random.default_rng(3)
    alloc = vehicle.allocation_matrix
    t_max = vehicle.max_torque_at_hover_nm
    for _ in range(200):
        thrust = vehicle.weight_n * rng.uniform(0.8, 1.2)
        torque = 0.3 * np.array(t_max) * rng.uniform(-1, 1, 3)
        w = mix(thrust, torque, params)
        np.testing.assert_allclose(alloc @ w**2, [thrust, *torque], rtol=1e-9,
                                   atol=1e-9 * vehicle.weight_n)


@pytest.mark.parametrize("vehicle", PRESETS, ids=lambda v: v.name)
def test_mixer_saturation_is_finite_in_range_and_keeps_roll_pitch(vehicle: Vehicle) -> None:
    params = pack_vehicle(vehicle)
    lo, hi = vehicle.min_rotor_speed_rad_s, vehicle.max_rotor_speed_rad_s
    alloc = vehicle.allocation_matrix
    rng = np.random.default_rng(4)
    for _ in range(500):
        thrust = vehicle.weight_n * rng.uniform(-2.0, 6.0)
        torque = np.array(vehicle.max_torque_at_hover_nm) * rng.uniform(-5, 5, 3)
        w = mix(thrust, torque, params)
        assert np.all(np.isfinite(w)) and np.all(w >= lo) and np.all(w <= hi)
    for bad in (np.nan, np.inf, -np.inf):
        w = mix(bad, np.array([bad, 0.1, bad]), params)
        assert np.all(np.isfinite(w)) and np.all(w >= lo) and np.all(w <= hi)
    # hover thrust, moderate roll torque, far too much yaw: roll and thrust kept, yaw cut
    roll = 0.3 * vehicle.max_torque_at_hover_nm[0]
    w = mix(vehicle.weight_n, np.array([roll, 0.0, 50.0]), params)
    wrench = alloc @ w**2
    assert wrench[0] == pytest.approx(vehicle.weight_n, rel=1e-9)
    assert wrench[1] == pytest.approx(roll, rel=1e-9)
    assert 0 < wrench[3] < 50.0
    # roll + pitch beyond authority: scaled down, direction kept, the whole range used
    big = np.array([4.0, -2.0, 0.0]) * vehicle.max_torque_at_hover_nm[0]
    w = mix(vehicle.weight_n, big, params)
    wrench = alloc @ w**2
    assert wrench[1] / wrench[2] == pytest.approx(-2.0, rel=1e-9)
    assert w.min() == pytest.approx(lo, abs=1e-6 * hi) and w.max() == pytest.approx(hi)


# --- rate loop ---------------------------------------------------------------------------------
@pytest.mark.parametrize("vehicle", PRESETS, ids=lambda v: v.name)
@pytest.mark.parametrize(("axis", "rate"), [(0, 2.0), (1, -2.0), (2, 1.5), (0, 8.0)])
def test_rate_step_settles(vehicle: Vehicle, axis: int, rate: float) -> None:
    """Body-rate step from hover: within 2% by 100 ms, overshoot < 5%, no cross-coupling."""
    params, gains = _setup(vehicle)
    sp = np.zeros(3)
    sp[axis] = rate
    traj = _fly(run_rates, hover_state(vehicle, (0.0, 0.0, 100.0)), 300, sp, vehicle.weight_n,
                params, gains)
    overshoot, settle = _step_metrics(traj[:, RATE + axis], rate)
    assert overshoot < 0.05
    assert settle < 0.1
    others = [RATE + k for k in range(3) if k != axis]
    assert np.abs(traj[:, others]).max() < 0.02 * abs(rate)


# --- attitude loop -----------------------------------------------------------------------------
def test_attitude_error_directions() -> None:
    gains = pack_gains(default_gains(RACER))
    level = quat_from_euler_zyx(0.0, 0.0, 0.0)
    w0 = np.zeros(3)
    assert attitude_control(level, w0, 0.1, 0.0, 0.0, 0.0, gains)[0] > 0
    assert attitude_control(level, w0, 0.0, 0.1, 0.0, 0.0, gains)[1] > 0
    assert attitude_control(level, w0, 0.0, 0.0, -0.1, 0.0, gains)[2] < 0
    np.testing.assert_allclose(attitude_control(level, w0, 0.0, 0.0, 0.0, 0.7, gains),
                               [0.0, 0.0, 0.7])
    # wrap-around: at yaw 179 deg, a 181 deg (= -179) setpoint is 2 deg ahead
    q = quat_from_euler_zyx(math.radians(179.0), 0.0, 0.0)
    sp = attitude_control(q, w0, 0.0, 0.0, math.radians(-179.0), 0.0, gains)
    assert sp[2] == pytest.approx(25.0 * math.radians(2.0), rel=1e-3)
    # large errors saturate at the vehicle's rate limits
    sp = attitude_control(level, w0, 2.5, -2.5, 3.0, 0.0, gains)
    np.testing.assert_allclose(np.abs(sp), RACER.max_body_rates_rad_s)


@pytest.mark.parametrize("vehicle", PRESETS, ids=lambda v: v.name)
@pytest.mark.parametrize(("axis", "deg", "settle_s"),
                         [(0, 20.0, 0.2), (1, -20.0, 0.2), (0, 60.0, 0.25), (2, 45.0, 0.3)])
def test_attitude_step_settles(vehicle: Vehicle, axis: int, deg: float, settle_s: float) -> None:
    params, gains = _setup(vehicle)
    target = np.zeros(3)
    target[axis] = math.radians(deg)
    traj = _fly(run_attitude, hover_state(vehicle, (0.0, 0.0, 100.0)), 600, *target, 0.0,
                vehicle.weight_n, params, gains)
    rpy = np.array([_euler_rpy(x) for x in traj])
    overshoot, settle = _step_metrics(rpy[:, axis], target[axis])
    assert overshoot < 0.05
    assert settle < settle_s
    others = [k for k in range(3) if k != axis]
    assert np.abs(rpy[:, others]).max() < math.radians(0.5)


def test_yaw_step_across_pi_goes_the_short_way() -> None:
    params, gains = _setup(RACER)
    x = hover_state(RACER, (0.0, 0.0, 100.0), math.radians(170.0))
    traj = _fly(run_attitude, x, 600, 0.0, 0.0, math.radians(-170.0), 0.0, RACER.weight_n,
                params, gains)
    assert traj[:, RATE + 2].min() > -1e-3  # turns positively through 180 deg
    yaw = np.unwrap([_euler_rpy(s)[2] for s in traj])
    assert yaw[-1] == pytest.approx(math.radians(190.0), abs=math.radians(0.2))


def test_combined_large_attitude_step() -> None:
    """60 deg roll and -40 deg pitch at once, with a 90 deg yaw change: the thrust axis first
    (tilt-prioritised error), kept while the yaw follows at its rate limit, then the whole
    target quaternion."""
    params, gains = _setup(RACER)
    traj = _fly(run_attitude, hover_state(RACER, (0.0, 0.0, 100.0)), 600, math.radians(60.0),
                math.radians(-40.0), math.radians(90.0), 0.0, RACER.weight_n, params, gains)
    q_des = quat_from_euler_zyx(math.radians(90.0), math.radians(-40.0), math.radians(60.0))
    z_des = rotmat_from_quat(q_des)[:, 2]
    z = np.array([rotmat_from_quat(x[QUAT:QUAT + 4])[:, 2] for x in traj])
    off = np.degrees(np.arccos(np.clip(z @ z_des, -1.0, 1.0)))
    assert off[0] > 60.0
    assert off[250:].max() < 0.5  # measured: 0.7 deg at 200 ms, <= 0.1 deg from 250 ms on
    assert traj[250:450, RATE + 2].min() > 0.95 * RACER.max_body_rates_rad_s[2]  # yawing flat out
    # 90 deg of yaw at the 5 rad/s limit take 0.31 s of the 0.6 s
    assert abs(float(traj[-1, QUAT:QUAT + 4] @ q_des)) > math.cos(math.radians(0.5) / 2)


# --- the full inner loop (flatness inversion) --------------------------------------------------
def _run(vehicle: Vehicle, x: np.ndarray, accel: np.ndarray, n: int, *, yaw: float = 0.0,
         yaw_rate: float = 0.0, ctrl: np.ndarray | None = None, gains: InnerLoopGains | None = None,
         wind: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    params = pack_vehicle(vehicle)
    g = pack_gains(gains or default_gains(vehicle))
    path, log = np.empty((n + 1, 3)), np.empty((n, LOG_SIZE))
    ctrl = new_inner_state() if ctrl is None else ctrl
    wind = np.zeros((n, 3)) if wind is None else wind
    x = run_inner(x, ctrl, accel, yaw, yaw_rate, n, DT, params, g, wind, path, log)
    return x, path, log


@pytest.mark.parametrize("vehicle", PRESETS, ids=lambda v: v.name)
def test_hover_holds_position(vehicle: Vehicle) -> None:
    x0 = hover_state(vehicle, (1.0, 2.0, 5.0), 0.4)
    x, path, log = _run(vehicle, x0, np.zeros(3), 2000, yaw=0.4)
    assert np.abs(path - x0[:3]).max() < 1e-9
    np.testing.assert_allclose(log[:, LOG_THRUST], vehicle.weight_n, rtol=1e-12)
    # from a disturbed attitude and spin: levels out and drifts only a little
    x0[QUAT:QUAT + 4] = quat_from_euler_zyx(0.4, 0.1, -0.15)
    x0[RATE:RATE + 3] = (2.0, -1.0, 1.0)
    x, path, _ = _run(vehicle, x0, np.zeros(3), 2000, yaw=0.4)
    assert np.abs(path - x0[:3]).max() < 0.3  # measured 0.14 m (no position feedback here)
    np.testing.assert_allclose(_euler_rpy(x), [0.0, 0.0, 0.4], atol=1e-3)
    assert np.linalg.norm(x[VEL:VEL + 3]) < 0.2


@pytest.mark.parametrize("vehicle", PRESETS, ids=lambda v: v.name)
@pytest.mark.parametrize("accel", [(2.0, 0.0, 0.0), (0.0, -3.0, 1.0), (0.0, 0.0, 3.0)])
def test_constant_acceleration_is_achieved(vehicle: Vehicle, accel: tuple[float, ...]) -> None:
    """Without drag the flown acceleration equals accel_des after the attitude transient."""
    v = replace(vehicle, drag_coefficient_kg_m=0.0, linear_drag_coefficient_kg_s=0.0)
    a = np.array(accel)
    x, path, log = _run(v, hover_state(v, (0.0, 0.0, 50.0), 0.3), a, 1500, yaw=0.3)
    flown = (path[1400] - 2 * path[1200] + path[1000]) / (0.2**2)
    np.testing.assert_allclose(flown, a, atol=0.02)  # measured <= 0.009 m/s^2
    roll, pitch = log[-1, LOG_ROLL_SP], log[-1, LOG_PITCH_SP]
    np.testing.assert_allclose(_euler_rpy(x), [roll, pitch, 0.3], atol=1e-3)
    assert log[-1, LOG_THRUST] == pytest.approx(
        v.mass_kg * np.linalg.norm(a + np.array([0.0, 0.0, GRAVITY_MPS2])), rel=1e-3)


def test_the_flight_honours_the_vehicles_tilt_limit() -> None:
    """An acceleration beyond the tilt cone (72 deg) is flown at the setpoint's bound
    (``TILT_SETPOINT_FRACTION`` of the 45 deg limit), vertical first (the height held); the
    same vehicle without a limit tilts to 72 deg."""
    a = np.array([30.0, 10.0, 0.0])
    tilts, heights = {}, {}
    for limit in (CRAZYFLIE.max_tilt_rad, math.pi):
        v = replace(CRAZYFLIE, max_tilt_rad=limit)
        x0 = hover_state(v, (0.0, 0.0, 50.0), 0.0)
        states = np.empty((1500, STATE_SIZE))
        params, g = pack_vehicle(v), pack_gains(default_gains(v))
        log = np.empty((1500, LOG_SIZE))
        run_inner(x0, new_inner_state(), a, 0.0, 0.0, 1500, DT, params, g, np.zeros((1500, 3)),
                  np.empty((1501, 3)), log, states)
        q = states[:, QUAT:QUAT + 4]
        tilt = np.degrees(np.arccos(np.clip(1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1, 1)))
        tilts[limit], heights[limit] = tilt, states[:, 2]
        bound = TILT_SETPOINT_FRACTION * limit if limit < math.pi else limit
        assert np.degrees(np.nanmax(log[:, LOG_TILT_SP])) <= math.degrees(bound) + 1e-9
        assert set(np.unique(log[:, LOG_SATURATED])) <= {0.0, 1.0}
    limited, free = tilts[CRAZYFLIE.max_tilt_rad], tilts[math.pi]
    held = TILT_SETPOINT_FRACTION * 45.0
    assert limited.max() <= 45.0
    assert limited[-500:].min() > held - 1.0  # flown at the setpoint's bound
    assert free[-500:].min() > 70.0  # tan(72 deg) = |(30, 10)| / g
    assert abs(heights[CRAZYFLIE.max_tilt_rad][-1] - 50.0) < 0.5  # vertical first


def test_constant_acceleration_with_drag_loses_the_drag() -> None:
    """The flatness map does not compensate drag: flown accel = accel_des - c |v| v / m."""
    a = np.array([3.0, 0.0, 0.0])
    _, path, _ = _run(RACER, hover_state(RACER, (0.0, 0.0, 50.0)), a, 1500)
    vel = (path[1201] - path[1199]) / (2 * DT)
    flown = (path[1300] - 2 * path[1200] + path[1100]) / (0.1**2)
    expected = a - RACER.drag_coefficient_kg_m * np.linalg.norm(vel) * vel / RACER.mass_kg
    assert vel[0] > 2.5
    np.testing.assert_allclose(flown, expected, atol=0.02)


def test_yaw_rate_feed_forward_removes_tracking_lag() -> None:
    rate = 2.0
    errors = []
    for ff in (0.0, rate):
        params, gains = _setup(RACER)
        x, ctrl = hover_state(RACER, (0.0, 0.0, 50.0)), new_inner_state()
        path, wind = np.empty((11, 3)), np.zeros((10, 3))
        err = []
        for k in range(100):  # 1 s, outer loop at 100 Hz
            yaw_des = rate * k * 0.01
            x = run_inner(x, ctrl, np.zeros(3), yaw_des, ff, 10, DT, params, gains, wind, path,
                          NO_LOG)
            err.append(abs(math.remainder(_euler_rpy(x)[2] - (yaw_des + rate * 0.01), math.tau)))
        errors.append(max(err[50:]))
    assert errors[1] < 0.2 * errors[0]
    assert errors[1] < math.radians(1.0)


def test_split_calls_equal_one_call_and_logs_are_consistent() -> None:
    params, gains = _setup(RACER)
    x0 = hover_state(RACER, (0.0, 0.0, 20.0))
    a = np.array([4.0, -2.0, 1.0])
    x_one, path_one, log_one = _run(RACER, x0, a, 1000, yaw=0.5)
    ctrl = new_inner_state()
    x = x0
    path, log = np.empty((101, 3)), np.empty((100, LOG_SIZE))
    paths = []
    for _ in range(10):
        x = run_inner(x, ctrl, a, 0.5, 0.0, 100, DT, params, gains, np.zeros((100, 3)), path,
                      log)
        paths.append(path[1:101].copy())
    np.testing.assert_array_equal(x, x_one)
    np.testing.assert_array_equal(np.concatenate(paths), path_one[1:])
    assert ctrl[C_STEP] == 1000
    assert len(LOG_COLUMNS) == LOG_SIZE == log_one.shape[1]
    np.testing.assert_array_equal(path_one[0], x0[:3])
    np.testing.assert_array_equal(path_one[-1], x_one[:3])
    states = np.empty((1000, STATE_SIZE))  # the optional per-step state record
    x_rec = run_inner(x0, new_inner_state(), a, 0.5, 0.0, 1000, DT, params, gains,
                      np.zeros((1000, 3)), np.empty((1001, 3)), NO_LOG, states)
    np.testing.assert_array_equal(x_rec, x_one)
    np.testing.assert_array_equal(states[-1], x_one)
    np.testing.assert_array_equal(states[:, :3], path_one[1:])
    # rotor commands respect the limits; the rate setpoints respect the rate limits
    cmds = log_one[:, LOG_ROTOR_CMD:LOG_ROTOR_CMD + 4]
    assert cmds.min() >= RACER.min_rotor_speed_rad_s
    assert cmds.max() <= RACER.max_rotor_speed_rad_s
    assert np.all(np.abs(log_one[:, LOG_RATE_SP:LOG_RATE_SP + 3])
                  <= np.array(RACER.max_body_rates_rad_s))
    # after the transient the rotors spin at the commands (motor lag settled)
    np.testing.assert_allclose(x_one[ROTOR:], cmds[-1], rtol=1e-3)


def test_wind_pushes_a_hovering_vehicle_downwind() -> None:
    n = 2000
    wind = np.tile([4.0, 0.0, 0.0], (n, 1))
    x, path, _ = _run(RACER, hover_state(RACER, (0.0, 0.0, 50.0)), np.zeros(3), n, wind=wind)
    assert path[-1, 0] > 1.0
    assert x[VEL] < 4.0 and x[VEL] > 0.0  # approaches the wind speed from below


def test_default_gains_for_a_custom_vehicle_and_validation() -> None:
    heavy = replace(RACER, name="heavy", mass_kg=1.4, motor_time_constant_s=0.03)
    g = default_gains(heavy)
    assert g.rate_kp_per_s[0] == pytest.approx(default_gains(RACER).rate_kp_per_s[0] * 2 / 3)
    assert g.max_rate_rad_s == heavy.max_body_rates_rad_s
    params, gains = pack_vehicle(heavy), pack_gains(g)
    traj = _fly(run_attitude, hover_state(heavy, (0.0, 0.0, 100.0)), 600, math.radians(30.0),
                0.0, 0.0, 0.0, heavy.weight_n, params, gains)
    overshoot, settle = _step_metrics(np.array([_euler_rpy(s)[0] for s in traj]),
                                      math.radians(30.0))
    assert overshoot < 0.1 and settle < 0.4
    with pytest.raises(ValueError):
        replace(g, attitude_period_steps=0)
    with pytest.raises(ValueError):
        replace(g, rate_kp_per_s=(1.0, -1.0, 1.0))


def test_cf21B_500_gains_are_crazyflows_mellinger_attitude_loop() -> None:
    """kw (20000) and kR (70000) PWM-unit gains through crazyflow's mixer are 172.6 rad/s^2
    per rad/s and 2 kR / kw = 7 1/s about roll (J_xx 25e-6); pitch scales with J_yy."""
    g = default_gains(CF21B_500)
    assert g.rate_kp_per_s[0] == pytest.approx(2 * 0.2 / 65535 * 0.035355 / 25e-6 * 2e4)
    assert g.rate_kp_per_s[1] == pytest.approx(g.rate_kp_per_s[0] * 25 / 28)
    assert g.attitude_kp_per_s == pytest.approx((7.0, 7.0, 10.0))
    assert g.rate_ki_per_s2[:2] == (0.0, 0.0) and g.attitude_kd == (0.0, 0.0, 0.0)
    assert g.rate_kd[0] == pytest.approx(g.rate_kp_per_s[0] / 100)  # kd_omega / kw = 200 / 2e4
    # crazyflow 0.4.0's 20 deg roll step through its attitude interface rises (10-90 %) in
    # 0.270 s without overshoot (bench_crossim.py --attitude); ours on our plant:
    params, gains = _setup(CF21B_500)
    traj = _fly(run_attitude, hover_state(CF21B_500, (0.0, 0.0, 100.0)), 800,
                math.radians(20.0), 0.0, 0.0, 0.0, CF21B_500.weight_n, params, gains)
    roll = np.array([_euler_rpy(x) for x in traj])[:, 0] / math.radians(20.0)
    t10, t90 = np.argmax(roll >= 0.1) * 1e-3, np.argmax(roll >= 0.9) * 1e-3
    assert t90 - t10 == pytest.approx(0.270, abs=0.01)
    assert roll.max() < 1.005


def test_the_firmwares_sine_error_and_torque_clip() -> None:
    """``attitude_error_sine`` makes the attitude error ``2 sin(a)`` where ours is ``4 sin(a/2)``
    (the firmware's ``vee(R_des^T R - R^T R_des)`` against our rotation-vector-like law, at
    crazyflow's kp_att = 2 kR / kw); the rate loop's output is clipped to
    ``max_angular_acceleration_rad_s2`` before the inertia, and the cf21B_500 has both."""
    g = replace(default_gains(RACER), max_rate_rad_s=(1e3, 1e3, 1e3))
    plain, sine = pack_gains(g), pack_gains(replace(g, attitude_error_sine=True))
    level, w0 = quat_from_euler_zyx(0.0, 0.0, 0.0), np.zeros(3)
    for deg in (5.0, 40.0, 68.0, 120.0):
        a = math.radians(deg)
        for axis in range(3):
            angles = [0.0, 0.0, 0.0]
            angles[axis] = a
            p = attitude_control(level, w0, angles[0], angles[1], angles[2], 0.0, plain)[axis]
            s = attitude_control(level, w0, angles[0], angles[1], angles[2], 0.0, sine)[axis]
            assert p == pytest.approx(25.0 * 2 * math.sin(a / 2), rel=1e-9)
            assert s == pytest.approx(25.0 * math.sin(a), rel=1e-9)
    # the clip: a rate step that asks for more than the bound gets the bound
    clipped = replace(g, max_angular_acceleration_rad_s2=(50.0, 60.0, 70.0))
    ctrl = new_inner_state()
    torque = rate_control(np.zeros(3), np.array([5.0, -5.0, 5.0]), ctrl, DT,
                          pack_vehicle(RACER), pack_gains(clipped))
    np.testing.assert_allclose(torque, np.array([50.0, -60.0, 70.0]) * RACER.inertia_kg_m2)
    with pytest.raises(ValueError, match="max_angular_acceleration_rad_s2"):
        replace(g, max_angular_acceleration_rad_s2=(1.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="attitude_error_sine"):
        replace(g, attitude_error_sine=1)  # type: ignore[arg-type]
    cfb = default_gains(CF21B_500)
    assert cfb.attitude_error_sine and not default_gains(CRAZYFLIE).attitude_error_sine
    # torque_pwm_max 32000 PWM units through the mixer: 276 rad/s^2 about roll
    assert cfb.max_angular_acceleration_rad_s2[0] == pytest.approx(
        2 * 0.2 / 65535 * 0.035355 / 25e-6 * 32000)
    assert default_gains(RACER).max_angular_acceleration_rad_s2 == (math.inf,) * 3


def test_acceleration_lag_is_the_slowest_inner_pole() -> None:
    racer, cfb = acceleration_lag_s(RACER), acceleration_lag_s(CF21B_500)
    assert racer[0] == racer[1] == pytest.approx(0.0181, abs=5e-4)
    assert cfb[0] == pytest.approx(0.128, abs=2e-3)
    assert racer[2] == RACER.motor_time_constant_s and cfb[2] == CF21B_500.motor_time_constant_s
    slow = replace(default_gains(RACER), attitude_kp_per_s=(5.0, 5.0, 5.0))
    assert acceleration_lag_s(RACER, slow)[0] > 0.15  # a slower attitude loop lags more
