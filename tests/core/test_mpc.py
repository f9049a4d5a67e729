"""The MPC: the unconstrained LQ optimum, bounds, prediction, fallbacks, and flight."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest

from trackdesigner.core.control.base import ControlLimits, Horizon, Reference
from trackdesigner.core.control.flat_model import flat_model
from trackdesigner.core.control.lqr import LQRController
from trackdesigner.core.control.mpc import (
    MIN_SPECIFIC_THRUST_MPS2,
    MPCConfig,
    MPCController,
    thrust_polyhedron,
)
from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.planning.pipeline import RACE_LIMIT_MARGIN, TimingSpec, plan_trajectory
from trackdesigner.core.sim.simulation import Termination, simulate
from trackdesigner.core.vehicle.dynamics import THRUST_HEADROOM_FRACTION, TILT_SETPOINT_FRACTION
from trackdesigner.core.vehicle.params import GRAVITY_MPS2, Vehicle, get_vehicle

from .helpers import curve_track

RACER = get_vehicle("racer")  # no tilt limit: the thrust ball
CPC = get_vehicle("cpc")
# the tilt cone: a racer whose inner loop holds its tilt setpoint to 67 deg
RACER_67 = replace(RACER, name="racer67",
                   max_tilt_rad=math.radians(67.0) / TILT_SETPOINT_FRACTION)


def make_horizon(N: int, dt: float, v: float = 3.0, a: float = 0.5) -> Horizon:
    """A reference accelerating gently along x at 2 m height."""
    t = np.arange(N + 1) * dt
    states = np.zeros((N + 1, 7))
    states[:, 0] = v * t + 0.5 * a * t**2
    states[:, 2] = 2.0
    states[:, 3] = v + a * t
    inputs = np.zeros((N + 1, 4))
    inputs[:, 0] = a
    return Horizon(states, inputs)


def ref_at(h: Horizon, k: int = 0) -> Reference:
    s, u = h.states[k], h.inputs[k]
    return Reference(s[:3], s[3:6], u[:3], float(s[6]), float(u[3]))


def lq_first_input(cfg: MPCConfig, x0: np.ndarray, h: Horizon) -> np.ndarray:
    """Independent reference: the sparse finite-horizon LQ problem (states and inputs as
    variables, dynamics as equalities) solved by a dense KKT system."""
    A, B = flat_model(1.0 / cfg.rate_hz)
    N, n, m = cfg.horizon, 7, 4
    nz = N * (n + m)
    H = np.zeros((nz, nz))
    g = np.zeros(nz)
    Q, R = np.diag(cfg.Q), np.diag(cfg.R)
    for k in range(N):
        iu = slice(k * m, (k + 1) * m)
        H[iu, iu] = R
        g[iu] = -R @ h.inputs[k]
        ix = slice(N * m + k * n, N * m + (k + 1) * n)
        W = Q * (cfg.terminal_factor if k == N - 1 else 1.0)
        H[ix, ix] = W
        g[ix] = -W @ h.states[k + 1]
    C = np.zeros((N * n, nz))
    d = np.zeros(N * n)
    for k in range(N):
        rows = slice(k * n, (k + 1) * n)
        C[rows, N * m + k * n:N * m + (k + 1) * n] = np.eye(n)
        C[rows, k * m:(k + 1) * m] = -B
        if k == 0:
            d[rows] = A @ x0
        else:
            C[rows, N * m + (k - 1) * n:N * m + k * n] = -A
    K = np.block([[H, C.T], [C, np.zeros((N * n, N * n))]])
    sol = np.linalg.solve(K, np.concatenate([-g, d]))
    return sol[:m]


@pytest.mark.parametrize("cfg", [MPCConfig(lag_compensation=False),
                                 MPCConfig(horizon=25, rate_hz=50.0, lag_compensation=False),
                                 MPCConfig(drag_compensation=False, terminal_factor=1.0,
                                           lag_compensation=False)])
def test_unconstrained_first_input_is_the_lq_solution(cfg: MPCConfig) -> None:
    mpc = MPCController(RACER, cfg)
    h = make_horizon(cfg.horizon, mpc.dt_s)
    x0 = h.states[0] + np.array([0.2, -0.1, 0.05, 0.1, 0.0, -0.05, 0.02])
    out = mpc.control(x0, ref_at(h), h)
    assert mpc.solver_calls == 0  # no bound active: no OSQP call was needed
    drag = (RACER.drag_coefficient_kg_m * np.linalg.norm(h.states[0, 3:6]) * h.states[0, 3:6]
            / RACER.mass_kg) if cfg.drag_compensation else 0.0
    u = lq_first_input(cfg, x0, h)
    # the command is handed on at the period's start: its ramp averages the planned input
    planned = out.accel_des_mps2 + 0.5 * mpc.dt_s * out.jerk_ff_mps3
    assert np.allclose(planned - drag, u[:3], atol=1e-9)
    assert out.yaw_rate_ff_rad_s == pytest.approx(u[3], abs=1e-9)


def test_lag_compensation_sends_the_plans_acceleration_the_lag_ahead() -> None:
    from trackdesigner.core.vehicle.inner import acceleration_lag_s
    from trackdesigner.core.vehicle.params import get_vehicle

    vehicle = get_vehicle("cf21B_500")
    on = MPCConfig(horizon=25, rate_hz=50.0, drag_compensation=False,
                   disturbance_observer=False, lag_compensation=True)
    off = replace(on, lag_compensation=False)
    a, b = MPCController(vehicle, on), MPCController(vehicle, off)
    h = make_horizon(on.horizon, a.dt_s)
    x0 = h.states[0] + np.array([0.2, -0.1, 0.05, 0.1, 0.0, -0.05, 0.02])
    out_on, out_off = a.control(x0, ref_at(h), h), b.control(x0, ref_at(h), h)
    plan = b._plan.reshape(on.horizon, 4)[:, :3]  # the same plan: only the command differs
    assert np.allclose(a._plan, b._plan, atol=1e-9)
    lead = np.array(acceleration_lag_s(vehicle)) / a.dt_s
    assert lead[0] > 5  # 0.128 s at 50 Hz
    k = np.floor(lead).astype(int)
    w = lead - k
    want = (1 - w) * plan[k, [0, 1, 2]] + w * plan[k + 1, [0, 1, 2]]
    ramp = 0.5 * a.dt_s * out_on.jerk_ff_mps3
    assert np.allclose(out_on.accel_des_mps2 + ramp, want, atol=1e-9)
    assert not np.allclose(out_on.accel_des_mps2, out_off.accel_des_mps2, atol=1e-3)


def test_the_observer_predicts_through_the_planned_commands_lag() -> None:
    from trackdesigner.core.vehicle.inner import acceleration_lag_s, feedforward_lag_s
    from trackdesigner.core.vehicle.params import get_vehicle

    vehicle = get_vehicle("cf21B_500")
    ff, att = feedforward_lag_s(vehicle), acceleration_lag_s(vehicle)
    assert ff[2] == att[2] == vehicle.motor_time_constant_s
    assert 0.0 < ff[0] < 0.5 * att[0]  # the rates fed forward: the rate loop's lag only
    plain = MPCController(vehicle, MPCConfig(horizon=25, rate_hz=50.0))
    assert plain.observer is not None and plain.observer.lag_s == ff
    assert not plain.lead_steps.any()
    led = MPCController(vehicle, MPCConfig(horizon=25, rate_hz=50.0, lag_compensation=True))
    assert led.observer is not None and led.observer.lag_s == att


def test_prediction_starts_at_the_current_state() -> None:
    mpc = MPCController(RACER, MPCConfig(lag_compensation=False))  # the command is u0
    h = make_horizon(mpc.horizon_steps, mpc.dt_s)
    x0 = h.states[0] + 0.3
    out = mpc.control(x0, ref_at(h), h)
    A, B = flat_model(mpc.dt_s)
    planned = out.accel_des_mps2 + 0.5 * mpc.dt_s * out.jerk_ff_mps3
    u0 = np.concatenate([planned - RACER.drag_coefficient_kg_m
                         * np.linalg.norm(h.states[0, 3:6]) * h.states[0, 3:6], [0.0]])
    u0[3] = out.yaw_rate_ff_rad_s
    assert np.allclose(out.predicted[0], (A @ x0 + B @ u0)[:3], atol=1e-9)
    assert out.predicted.shape == out.reference_horizon.shape == (mpc.horizon_steps, 3)
    assert np.allclose(out.reference_horizon, h.states[1:, :3])


def test_hover_is_held() -> None:
    mpc = MPCController(RACER)
    N = mpc.horizon_steps
    states = np.zeros((N + 1, 7))
    states[:, 2] = 3.0
    h = Horizon(states, np.zeros((N + 1, 4)))
    out = mpc.control(states[0], ref_at(h), h)
    assert np.allclose(out.accel_des_mps2, 0.0, atol=1e-12) and out.yaw_rate_ff_rad_s == 0.0
    track = curve_track(3, radius=5.0, start=True)
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=0.5)).trajectory
    res = simulate(track, traj, RACER, MPCController(RACER))
    assert res.termination is Termination.FINISHED


@pytest.mark.parametrize("vehicle", [RACER, RACER_67], ids=["ball", "cone"])
@pytest.mark.parametrize("offset", [[30.0, 0, 0], [0, -40.0, 0], [0, 0, 25.0], [0, 0, -25.0],
                                    [15.0, 15.0, 15.0]])
def test_far_references_get_bounded_finite_inputs(offset: list[float], vehicle: Vehicle
                                                  ) -> None:
    # the plan's first input (with the lag compensation the command reads the plan further
    # on, whose bounds are those of its own step: see the lag-compensation test)
    mpc = MPCController(vehicle, MPCConfig(lag_compensation=False))
    h = make_horizon(mpc.horizon_steps, mpc.dt_s)
    x0 = h.states[0].copy()
    x0[:3] += offset
    x0[6] = math.pi  # and a half-turn of yaw
    out = mpc.control(x0, ref_at(h), h)
    planned = out.accel_des_mps2 + 0.5 * mpc.dt_s * out.jerk_ff_mps3  # what the bounds hold
    f = planned + np.array([0.0, 0.0, GRAVITY_MPS2])
    assert np.all(np.isfinite(f)) and np.isfinite(out.yaw_rate_ff_rad_s)
    lim = mpc.limits
    if lim.tilt_limited:
        assert math.atan2(math.hypot(f[0], f[1]), f[2]) <= lim.max_tilt_rad + 1e-6
    elif not out.fallback:  # solved: the thrust along the reference's direction stays up
        f_ref = h.inputs[0, :3] + (planned - mpc._plan[:3]) + np.array([0.0, 0.0, GRAVITY_MPS2])
        assert f @ f_ref / np.linalg.norm(f_ref) >= MIN_SPECIFIC_THRUST_MPS2 - 1e-4
    assert np.linalg.norm(f) <= lim.max_thrust_mps2 * (1.0 + 1e-6)  # OSQP's eps_rel
    assert abs(out.yaw_rate_ff_rad_s) <= lim.max_yaw_rate_rad_s + 1e-6
    assert mpc.solver_calls == 1


def test_polyhedron_is_inscribed() -> None:
    """Every vertex direction accepted by the tilt-cone polyhedron is within the true limits."""
    mpc = MPCController(RACER_67)
    G, h = thrust_polyhedron(mpc.limits)
    rng = np.random.default_rng(1)
    f = rng.uniform(-40, 40, size=(20000, 3))
    inside = np.all(f @ G.T <= h, axis=1)
    assert inside.sum() > 1000
    fi = f[inside]
    tilt = np.arctan2(np.hypot(fi[:, 0], fi[:, 1]), fi[:, 2])
    assert np.all(tilt <= mpc.limits.max_tilt_rad + 1e-12)
    assert np.all(np.linalg.norm(fi, axis=1) <= mpc.limits.max_thrust_mps2 + 1e-12)


def _vertices(G: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Every vertex of {f : G f <= h} (bounded), by brute force over the triples of planes
    (vectorised: all triples solved at once)."""
    triples = np.array(list(itertools.combinations(range(G.shape[0]), 3)))
    A = G[triples]  # (T, 3, 3)
    ok = np.abs(np.linalg.det(A)) >= 1e-9
    v = np.linalg.solve(A[ok], h[triples[ok]][..., None])[..., 0]
    return v[np.all(v @ G.T <= h[None, :] + 1e-9, axis=1)]


def test_ball_polyhedron_is_inscribed_and_covers_every_direction() -> None:
    """Without a tilt limit: every vertex within the max thrust (some on it), the thrust
    straight down and every other direction available to at least 97 % of the max: more
    than a race line planned to 95 % of the thrust above gravity asks for."""
    tmax = CPC.max_thrust_mps2
    G, h = thrust_polyhedron(ControlLimits.of(CPC))
    assert G.shape == (92, 3) and np.allclose(np.linalg.norm(G, axis=1), 1.0)
    race_thrust = GRAVITY_MPS2 + RACE_LIMIT_MARGIN * (tmax - GRAVITY_MPS2)
    verts = _vertices(G, h)
    norms = np.linalg.norm(verts, axis=1)
    assert verts.shape[0] >= 40
    assert norms.max() <= tmax * (1 + 1e-9) and norms.max() >= tmax * (1 - 1e-9)
    # reach along random directions (downward included): the polyhedron's radial function
    rng = np.random.default_rng(2)
    d = rng.normal(size=(5000, 3))
    d = np.vstack([d / np.linalg.norm(d, axis=1, keepdims=True), [[0, 0, -1.0], [0, 0, 1.0],
                                                                  [1.0, 0, 0]]])
    reach = np.min(h[None, :] / np.maximum(d @ G.T, 1e-12), axis=1)
    assert reach.min() >= 0.97 * tmax and reach.max() <= tmax * (1 + 1e-9)
    assert reach.min() >= race_thrust
    assert reach[-3] >= 0.97 * tmax  # inverted thrust, straight down
    assert np.all(d[reach > 0] @ G.T <= h[None, :] / reach[reach > 0, None] + 1e-9)
    # and the tilt-limited vehicle keeps the cone (f_z >= f_min: no downward thrust)
    Gc, hc = thrust_polyhedron(ControlLimits.of(RACER_67))
    assert np.any(np.all(Gc[:, None, :] * np.array([0.0, 0.0, -1.0]) <= 0, axis=2)) \
        and not np.all(Gc @ np.array([0.0, 0.0, -1.0]) <= hc)


def test_inverted_reference_is_tracked_without_a_tilt_limit() -> None:
    """A horizon that asks for thrust straight down (the top of a loop): the MPC's command
    follows it (a tilt cone would forbid any of it), within the ball and along the
    reference's direction."""
    mpc = MPCController(CPC)
    N = mpc.horizon_steps
    states = np.zeros((N + 1, 7))
    states[:, 2] = 5.0
    inputs = np.zeros((N + 1, 4))
    inputs[:, 2] = -2.0 * GRAVITY_MPS2  # f = -g e_z: inverted, 9.81 m/s^2 of thrust
    states[:, 5] = inputs[0, 2] * np.arange(N + 1) * mpc.dt_s
    states[:, 2] = 5.0 + 0.5 * inputs[0, 2] * (np.arange(N + 1) * mpc.dt_s) ** 2
    h = Horizon(states, inputs)
    x0 = states[0] + np.array([0.3, -0.2, 0.4, 0.0, 0.0, 0.0, 0.0])
    out = mpc.control(x0, ref_at(h), h)
    f = out.accel_des_mps2 + 0.5 * mpc.dt_s * out.jerk_ff_mps3 + [0.0, 0.0, GRAVITY_MPS2]
    assert f[2] < -0.8 * GRAVITY_MPS2  # pointing down
    assert np.linalg.norm(f) <= CPC.max_thrust_mps2 + 1e-6
    # far above: more downward thrust than the vehicle has; the ball bounds it (at >= 93 %)
    mpc.reset()
    out = mpc.control(states[0] + [0.0, 0.0, 40.0, 0.0, 0.0, 0.0, 0.0], ref_at(h), h)
    f = mpc._plan[:3] + np.array([0.0, 0.0, GRAVITY_MPS2])
    assert mpc.solver_calls == 1 and not out.fallback
    assert 0.93 * CPC.max_thrust_mps2 <= -f[2] <= CPC.max_thrust_mps2 + 1e-6
    # far below: it would turn the thrust up; the lower bound along the reference's
    # direction (down) keeps it at f_min that way instead
    mpc.reset()
    out = mpc.control(states[0] + [0.0, 0.0, -40.0, 0.0, 0.0, 0.0, 0.0], ref_at(h), h)
    f = mpc._plan[:3] + np.array([0.0, 0.0, GRAVITY_MPS2])
    assert mpc.solver_calls == 1 and not out.fallback
    assert -f[2] == pytest.approx(MIN_SPECIFIC_THRUST_MPS2, abs=1e-3)


def test_under_a_tilt_limit_the_mpc_keeps_the_thrust_above_the_rotors_floor() -> None:
    """A tilt-limited vehicle's MPC commands at least the rotors' floor plus the loops'
    headroom of vertical thrust (near the floor the attitude loop cannot stop a rotation: the
    cf21B_500's IROS 2022 flight tilted past its limit there): far above a hovering
    reference, where it would fall, it falls at that floor and no faster."""
    cfb = get_vehicle("cf21B_500")
    lim = cfb.limits
    floor = lim.min_thrust_mps2 + THRUST_HEADROOM_FRACTION * (lim.max_thrust_mps2
                                                               - lim.min_thrust_mps2)
    assert ControlLimits.of(cfb).thrust_floor_mps2 == pytest.approx(floor)
    assert MIN_SPECIFIC_THRUST_MPS2 < floor < 0.5 * GRAVITY_MPS2
    assert ControlLimits.of(CPC).thrust_floor_mps2 == 0.0  # no tilt limit: the ball's rules
    mpc = MPCController(cfb)
    N = mpc.horizon_steps
    states = np.zeros((N + 1, 7))
    states[:, 2] = 1.0
    h = Horizon(states, np.zeros((N + 1, 4)))
    out = mpc.control(states[0] + [0.0, 0.0, 3.0, 0.0, 0.0, 0.0, 0.0], ref_at(h), h)
    f = mpc._plan[:3] + np.array([0.0, 0.0, GRAVITY_MPS2])
    assert mpc.solver_calls == 1 and not out.fallback
    assert f[2] == pytest.approx(floor, abs=1e-3)


def test_failed_solves_fall_back_and_are_counted() -> None:
    track = curve_track(6, radius=8.0, start=True)
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=12.0)).trajectory
    mpc = MPCController(RACER, MPCConfig(max_iter=1))
    res = simulate(track, traj, RACER, mpc)
    assert res.fallbacks > 0 and res.metrics["controller_fallbacks"] == res.fallbacks
    assert np.all(np.isfinite(res.commands))


def test_mpc_beats_lqr_where_the_reference_asks_too_much() -> None:
    """Slightly beyond the limits (max ratio ~1.1, tilt and yaw rate, with the racer limited
    to 67 deg of tilt): the MPC respects them along the horizon."""
    track = curve_track(6, radius=20.0, start=True, closed=True, laps=2)
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=9.0)).trajectory
    lqr = simulate(track, traj, RACER_67, LQRController(RACER_67)).metrics
    mpc = simulate(track, traj, RACER_67, MPCController(RACER_67)).metrics
    assert mpc["completed"] and mpc["gates_passed"] == mpc["gates_total"]
    assert mpc["rmse_position_m"] < lqr["rmse_position_m"]


@pytest.mark.parametrize("kwargs", [{"horizon": 0}, {"horizon": True}, {"rate_hz": 0.0},
                                    {"R": (0.1, 0.1, 0.1, 0.0)}, {"Q": (1.0,) * 6}])
def test_bad_config_is_refused(kwargs: dict) -> None:
    with pytest.raises(InvalidOptionError):
        MPCConfig(**kwargs)


def test_missing_horizon_is_refused() -> None:
    mpc = MPCController(RACER)
    h = make_horizon(3, mpc.dt_s)
    with pytest.raises(InvalidOptionError, match="horizon"):
        mpc.control(h.states[0], ref_at(h), h)
