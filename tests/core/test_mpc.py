"""The MPC: the unconstrained LQ optimum, bounds, prediction, fallbacks, and flight."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trackdesigner.core.control.base import Horizon, Reference
from trackdesigner.core.control.flat_model import flat_model
from trackdesigner.core.control.lqr import LQRController
from trackdesigner.core.control.mpc import MPCConfig, MPCController, thrust_polyhedron
from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.sim.simulation import Termination, simulate
from trackdesigner.core.vehicle.params import GRAVITY_MPS2, get_vehicle

from .helpers import curve_track

RACER = get_vehicle("racer")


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


@pytest.mark.parametrize("cfg", [MPCConfig(), MPCConfig(horizon=25, rate_hz=50.0),
                                 MPCConfig(drag_compensation=False, terminal_factor=1.0)])
def test_unconstrained_first_input_is_the_lq_solution(cfg: MPCConfig) -> None:
    mpc = MPCController(RACER, cfg)
    h = make_horizon(cfg.horizon, mpc.dt_s)
    x0 = h.states[0] + np.array([0.2, -0.1, 0.05, 0.1, 0.0, -0.05, 0.02])
    out = mpc.control(x0, ref_at(h), h)
    assert mpc.solver_calls == 0  # no bound active: no OSQP call was needed
    drag = (RACER.drag_coefficient_kg_m * np.linalg.norm(h.states[0, 3:6]) * h.states[0, 3:6]
            / RACER.mass_kg) if cfg.drag_compensation else 0.0
    u = lq_first_input(cfg, x0, h)
    assert np.allclose(out.accel_des_mps2 - drag, u[:3], atol=1e-9)
    assert out.yaw_rate_ff_rad_s == pytest.approx(u[3], abs=1e-9)


def test_prediction_starts_at_the_current_state() -> None:
    mpc = MPCController(RACER)
    h = make_horizon(mpc.horizon_steps, mpc.dt_s)
    x0 = h.states[0] + 0.3
    out = mpc.control(x0, ref_at(h), h)
    A, B = flat_model(mpc.dt_s)
    u0 = np.concatenate([out.accel_des_mps2 - RACER.drag_coefficient_kg_m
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


@pytest.mark.parametrize("offset", [[30.0, 0, 0], [0, -40.0, 0], [0, 0, 25.0], [0, 0, -25.0],
                                    [15.0, 15.0, 15.0]])
def test_far_references_get_bounded_finite_inputs(offset: list[float]) -> None:
    mpc = MPCController(RACER)
    h = make_horizon(mpc.horizon_steps, mpc.dt_s)
    x0 = h.states[0].copy()
    x0[:3] += offset
    x0[6] = math.pi  # and a half-turn of yaw
    out = mpc.control(x0, ref_at(h), h)
    f = out.accel_des_mps2 + np.array([0.0, 0.0, GRAVITY_MPS2])
    assert np.all(np.isfinite(f)) and np.isfinite(out.yaw_rate_ff_rad_s)
    lim = mpc.limits
    assert math.atan2(math.hypot(f[0], f[1]), f[2]) <= lim.max_tilt_rad + 1e-6
    assert np.linalg.norm(f) <= lim.max_thrust_mps2 + 1e-6
    assert abs(out.yaw_rate_ff_rad_s) <= lim.max_yaw_rate_rad_s + 1e-6
    assert mpc.solver_calls == 1


def test_polyhedron_is_inscribed() -> None:
    """Every vertex direction accepted by the polyhedron is within the true limits."""
    mpc = MPCController(RACER)
    G, h = thrust_polyhedron(mpc.limits)
    rng = np.random.default_rng(1)
    f = rng.uniform(-40, 40, size=(20000, 3))
    inside = np.all(f @ G.T <= h, axis=1)
    assert inside.sum() > 1000
    fi = f[inside]
    tilt = np.arctan2(np.hypot(fi[:, 0], fi[:, 1]), fi[:, 2])
    assert np.all(tilt <= mpc.limits.max_tilt_rad + 1e-12)
    assert np.all(np.linalg.norm(fi, axis=1) <= mpc.limits.max_thrust_mps2 + 1e-12)


def test_failed_solves_fall_back_and_are_counted() -> None:
    track = curve_track(6, radius=8.0, start=True)
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=12.0)).trajectory
    mpc = MPCController(RACER, MPCConfig(max_iter=1))
    res = simulate(track, traj, RACER, mpc)
    assert res.fallbacks > 0 and res.metrics["controller_fallbacks"] == res.fallbacks
    assert np.all(np.isfinite(res.commands))


def test_mpc_beats_lqr_where_the_reference_asks_too_much() -> None:
    """Slightly beyond the limits (max ratio ~1.1): the MPC respects them along the horizon."""
    track = curve_track(6, radius=20.0, start=True, closed=True, laps=2)
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=9.0)).trajectory
    lqr = simulate(track, traj, RACER, LQRController(RACER)).metrics
    mpc = simulate(track, traj, RACER, MPCController(RACER)).metrics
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
