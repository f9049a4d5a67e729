"""The disturbance observer and the offset-free LQR and MPC (core/control/observer.py)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from trackdesigner.core.control.base import Horizon, Reference
from trackdesigner.core.control.lqr import LQRController
from trackdesigner.core.control.mpc import MPCConfig, MPCController
from trackdesigner.core.control.observer import DisturbanceObserver, ObserverConfig
from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.vehicle.params import get_vehicle


def test_the_estimate_converges_to_a_constant_disturbance() -> None:
    dt, d = 0.05, np.array([1.5, -0.7, 2.0])
    ob = DisturbanceObserver(dt)
    p, v = np.zeros(3), np.zeros(3)
    ob.update(p, v)
    rng = np.random.default_rng(0)
    for k in range(100):
        m = rng.normal(size=3)  # whatever the controller meant: the estimate is of d only
        ob.commanded(m)
        p, v = p + dt * v + 0.5 * dt**2 * (m + d), v + dt * (m + d)
        est = ob.update(p, v)
        if k == 3:
            assert np.all(np.abs(est - d) > 0.1 * np.abs(d))  # not at once: filtered
    assert np.allclose(est, d, atol=1e-6)


def test_no_disturbance_no_estimate_and_the_estimate_is_bounded() -> None:
    dt = 0.02
    ob = DisturbanceObserver(dt)
    p, v = np.array([1.0, 2.0, 3.0]), np.array([4.0, 0.0, -1.0])
    ob.update(p, v)
    for _ in range(50):
        m = np.array([0.0, 1.0, -2.0])
        ob.commanded(m)
        p, v = p + dt * v + 0.5 * dt**2 * m, v + dt * m
        assert np.allclose(ob.update(p, v), 0.0, atol=1e-9)
    ob.commanded(np.zeros(3))
    ob.update(p + 100.0, v)  # a teleport: the designer's reset
    assert np.all(np.abs(ob.estimate_mps2) <= ob.config.max_accel_mps2)
    ob.reset()
    assert np.allclose(ob.estimate_mps2, 0.0)
    with pytest.raises(InvalidOptionError, match="disturbance_rate_std"):
        ObserverConfig(disturbance_rate_std=0.0)


def _hover_ref() -> Reference:
    return Reference(np.array([0.0, 0.0, 2.0]), np.zeros(3), np.zeros(3), 0.0, 0.0)


def _steady_error(controller: LQRController | MPCController, bias: np.ndarray,
                  seconds: float = 8.0) -> np.ndarray:
    """Hold a hover on the double integrator with a constant unmodelled acceleration
    ``bias``: the position error at the end, (3,)."""
    ref = _hover_ref()
    x = ref.state.copy()
    dt = controller.dt_s
    N = controller.horizon_steps
    horizon = Horizon(np.tile(ref.state, (N + 1, 1)), np.zeros((N + 1, 4))) if N else None
    for _ in range(int(seconds / dt)):
        out = controller.control(x, ref, horizon)
        a = out.accel_des_mps2 + 0.5 * dt * out.jerk_ff_mps3 + bias  # the period's mean
        x[:3] += dt * x[3:6] + 0.5 * dt**2 * a
        x[3:6] += dt * a
    return x[:3] - ref.position_m


@pytest.mark.parametrize("kind", ["lqr", "mpc"])
def test_the_observer_removes_the_offset_a_constant_wind_leaves(kind: str) -> None:
    """A constant unmodelled acceleration (a steady wind on the drag-free crazyflie): without
    the observer the controllers settle off the reference (a proportional loop needs an error
    to push back); with it the error goes to zero."""
    vehicle = get_vehicle("crazyflie")
    bias = np.array([1.2, -0.8, 0.5])

    def make(observer: bool) -> LQRController | MPCController:
        if kind == "lqr":
            return LQRController(vehicle, disturbance_observer=observer)
        return MPCController(vehicle, MPCConfig(disturbance_observer=observer))

    plain = _steady_error(make(False), bias)
    offset_free = _steady_error(make(True), bias)
    assert np.linalg.norm(plain) > 0.02, plain
    assert np.linalg.norm(offset_free) < 1e-3, offset_free


def test_a_heavier_drone_than_planned_sinks_without_the_observer() -> None:
    """The plant 15 % heavier than the model the controllers and the inner loops use: the
    thrust they command falls short, and only the observer's estimate makes it up."""
    from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
    from trackdesigner.core.sim.simulation import SimConfig, Simulation
    from trackdesigner.core.track.model import Gate, StartPose, Track

    racer = get_vehicle("racer")
    heavy = replace(racer, mass_kg=1.15 * racer.mass_kg)
    track = Track("line", (Gate((10.0, 0.0, 2.0)), Gate((20.0, 0.0, 2.0))),
                  start=StartPose((0.0, 0.0, 2.0), 0.0))
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=4.0)).trajectory
    err = {}
    for observer in (False, True):
        sim = Simulation(track, traj, racer, LQRController(racer, disturbance_observer=observer),
                         SimConfig(log=False), plant=heavy)
        m = sim.run().metrics
        err[observer] = m["rmse_position_m"]
    same = Simulation(track, traj, racer, LQRController(racer), SimConfig(log=False)).run()
    assert err[False] > 3.0 * err[True], err
    assert err[True] < 2.0 * same.metrics["rmse_position_m"] + 0.01


def test_a_modelled_lag_is_not_estimated_as_a_disturbance() -> None:
    """A plant whose acceleration follows the command with the modelled first-order lag (and
    a constant disturbance): the estimate is the disturbance alone; without the lag model
    the lag shows up in it."""
    dt, tau, d = 0.02, 0.128, np.array([0.3, 0.0, -0.2])

    def fly(lag: float) -> float:
        ob = DisturbanceObserver(dt, lag_s=(lag, lag, lag))
        p, v, a, h = np.zeros(3), np.zeros(3), np.zeros(3), 1e-4
        ob.update(p, v)
        worst = 0.0
        for k in range(150):
            m = np.array([3.0 * np.sin(0.3 * k), 1.0 if k < 40 else -1.0, 0.0])
            ob.commanded(m)
            for _ in range(200):
                a += h * (m - a) / tau
                v += h * (a + d)
                p += h * v
            est = ob.update(p, v)
            if k > 60:
                worst = max(worst, float(np.abs(est - d).max()))
        return worst

    assert fly(tau) < 0.01
    assert fly(0.0) > 0.3


def test_no_lag_is_the_plain_model_and_bad_lags_are_refused() -> None:
    from trackdesigner.core.control.observer import observer_model

    dt = 0.02
    A, B = observer_model(dt)
    for ax in range(3):
        np.testing.assert_allclose(A[ax, :3, :3], [[1, dt, dt**2 / 2], [0, 1, dt], [0, 0, 1]])
        np.testing.assert_allclose(A[ax, :, 3], 0.0)
        np.testing.assert_allclose(B[ax], [dt**2 / 2, dt, 0.0, 1.0])
    with pytest.raises(InvalidOptionError, match="lag"):
        observer_model(dt, (0.1, -0.1, 0.0))


def test_a_lag_is_modelled_only_beyond_a_control_period() -> None:
    from trackdesigner.core.control.lqr import LQRController
    from trackdesigner.core.control.mpc import MPCConfig, MPCController
    from trackdesigner.core.control.observer import MODELLED_LAG_PERIODS, modelled_lag_s
    from trackdesigner.core.vehicle.inner import acceleration_lag_s, feedforward_lag_s
    from trackdesigner.core.vehicle.params import get_vehicle

    assert modelled_lag_s((0.011, 0.05, 0.02), 0.02) == (0.0, 0.05, 0.0)
    assert modelled_lag_s((0.011, 0.05, 0.025), 0.02) == (0.0, 0.05, 0.025)
    assert MODELLED_LAG_PERIODS == 1.0
    slow, fast = get_vehicle("cf21B_500"), get_vehicle("cpc")
    mpc = MPCConfig(horizon=25, rate_hz=50.0)
    # the cf21B_500's lags are several periods: modelled; the cpc's about one: not
    cf = MPCController(slow, mpc).observer
    assert cf is not None and cf.lag_s == feedforward_lag_s(slow)
    cp = MPCController(fast, mpc).observer
    assert cp is not None and cp.lag_s == (0.0, 0.0, 0.0)
    lq = LQRController(slow, 50.0).observer
    assert lq is not None and lq.lag_s == acceleration_lag_s(slow)
