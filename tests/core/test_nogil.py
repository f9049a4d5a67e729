"""The numba kernels release the GIL (``nogil=True``) and stay deterministic across threads.

The designer's live flight and the REST API's jobs fly in threads of their own; with the
kernels releasing the GIL those flights run side by side, and each must get exactly the result
a flight alone gets.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from types import ModuleType

import numpy as np
import pytest
from numba.core.registry import CPUDispatcher

from trackdesigner.core.control.lqr import LQRController
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.sim import referee
from trackdesigner.core.sim.disturbances import WindConfig
from trackdesigner.core.sim.simulation import SimConfig, Simulation
from trackdesigner.core.vehicle import dynamics, flatness, inner
from trackdesigner.core.vehicle.params import RACER

from .helpers import curve_track

KERNEL_MODULES = (dynamics, inner, flatness, referee)
THREADS = 2


def _dispatchers(module: ModuleType) -> dict[str, CPUDispatcher]:
    return {name: obj for name, obj in vars(module).items()
            if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == module.__name__}


@pytest.mark.parametrize("module", KERNEL_MODULES, ids=lambda m: m.__name__.rsplit(".", 1)[1])
def test_every_kernel_releases_the_gil(module: ModuleType) -> None:
    kernels = _dispatchers(module)
    assert kernels, f"no numba kernels found in {module.__name__}"
    held = sorted(name for name, k in kernels.items() if not k.targetoptions.get("nogil"))
    assert not held, f"{module.__name__}: compiled without nogil=True: {held}"


def _in_threads(run: Callable[[], np.ndarray], n: int = THREADS) -> list[np.ndarray]:
    """``run()`` in ``n`` threads started together; their results (a failure re-raised)."""
    results: list[np.ndarray | None] = [None] * n
    errors: list[BaseException] = []
    start = threading.Barrier(n)

    def worker(i: int) -> None:
        try:
            start.wait()
            results[i] = run()
        except BaseException as e:  # re-raised in the main thread below
            errors.append(e)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120.0)
    assert not any(t.is_alive() for t in threads), "a thread did not finish"
    if errors:
        raise errors[0]
    return [r for r in results if r is not None]


def test_the_inner_loop_gives_the_same_flight_in_parallel_threads() -> None:
    params, gains = dynamics.pack_vehicle(RACER), inner.pack_gains(inner.default_gains(RACER))
    n = 5000
    rng = np.random.default_rng(7)
    wind = rng.normal(0.0, 1.0, (n, 3))
    accel = np.array([1.5, -0.8, 0.4])

    def fly() -> np.ndarray:
        x = dynamics.hover_state(RACER, np.array([0.0, 0.0, 2.0]), 0.3)
        ctrl = inner.new_inner_state()
        path = np.empty((n + 1, 3))
        log = np.empty((n, inner.LOG_SIZE))
        states = np.empty((n, dynamics.STATE_SIZE))
        x = inner.run_inner(x, ctrl, accel, 0.3, 0.1, n, 1e-3, params, gains, wind, path, log,
                            states)
        return np.concatenate([x, ctrl, path.ravel(), log.ravel(), states.ravel()])

    alone = fly()
    assert np.all(np.isfinite(alone))
    for got in _in_threads(fly):
        assert np.array_equal(got, alone)


def test_simulations_in_parallel_threads_match_one_alone() -> None:
    track = curve_track(4, radius=10.0)
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=4.0)).trajectory
    config = SimConfig(duration_s=1.5, wind=WindConfig((1.0, 0.0, 0.0), 0.5))

    def fly() -> np.ndarray:
        sim = Simulation(track, traj, RACER, LQRController(RACER), config,
                         np.random.default_rng(3))
        res = sim.run()
        return np.concatenate([res.states.ravel(), res.commands.ravel(),
                               [res.gates_passed]])

    alone = fly()
    for got in _in_threads(fly):
        assert np.array_equal(got, alone)
