"""Learning across laps (core/control/ilc.py) and the per-lap RMSE of a flight."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trackdesigner.core.control.ilc import ILCConfig, LapLearner, lap_windows_s
from trackdesigner.core.control.lqr import LQRController
from trackdesigner.core.control.mpc import MPCConfig, MPCController
from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.frames import quat_from_euler_zyx
from trackdesigner.core.planning.minsnap import PlannerOptions
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.sim.simulation import SimConfig, Simulation
from trackdesigner.core.track.model import Gate, StartPose, Track
from trackdesigner.core.vehicle.params import get_vehicle


def _learner(laps: int = 3, P: int = 4, seg_s: float = 1.0, dt: float = 0.02,
             config: ILCConfig | None = None) -> LapLearner:
    passages = np.arange(1, laps * P + 1) * seg_s  # the start segment is 1 s too
    times = np.arange(0.0, passages[-1] + 1.0, dt)
    return LapLearner(times, passages, P, dt, config)


def test_a_repeated_error_is_learned_smoothly_for_every_lap_ahead() -> None:
    cfg = ILCConfig(gain=0.5, lead_steps=0)
    L = _learner(config=cfg)
    pattern = lambda ph: 0.01 * np.sin(2 * np.pi * ph)  # noqa: E731 - the same every segment
    for k in range(L.error.shape[0]):
        L.record(k, np.array([pattern(L.phase[k]), 0.0, 0.0]))
    assert not L.due(3.9) and L.due(4.0)  # lap 0 ends at its last passage (t = 4 s)
    idx, _ = L.corrections()
    lap1 = (L.segment >= 4) & (L.segment < 8)
    steady = lap1 & (L.segment > 4)  # past the blend of the lap's first segment
    assert set(np.flatnonzero(lap1)) <= set(idx.tolist())
    want = 0.5 * pattern(L.phase[steady])
    assert np.allclose(L.delta[steady, 0], want, atol=0.1 * 0.005)  # the low-pass's share
    # the laps ahead got it too, and nothing jumps anywhere (each lap's start blends in)
    assert np.allclose(L.delta[(L.segment > 8) & (L.segment < 12), 0],
                       0.5 * pattern(L.phase[(L.segment > 8) & (L.segment < 12)]), atol=5e-4)
    assert np.abs(np.diff(L.delta[:, 0])).max() < 0.002
    assert np.allclose(L.delta[L.segment < 4], 0.0)  # the lap flown is left alone
    assert L.lap_done == 1 and not L.due(4.5) and L.due(8.0)


def test_options_and_lap_windows() -> None:
    for bad in ({"gain": 0.0}, {"gain": 2.0}, {"cutoff_hz": -1.0}, {"lead_steps": 30},
                {"max_correction_m": 0.0}):
        with pytest.raises(InvalidOptionError, match="ILC"):
            ILCConfig(**bad)  # type: ignore[arg-type]
    assert lap_windows_s(np.arange(1.0, 9.0), 4, 10.0) == [(0.0, 4.0), (4.0, 8.0)]
    assert lap_windows_s(np.arange(1.0, 4.0), 4, 10.0) == [(0.0, 10.0)]


def _square(laps: int) -> Track:
    def gate(x: float, y: float, yaw: float) -> Gate:
        return Gate((x, y, 2.0), tuple(quat_from_euler_zyx(math.radians(yaw), 0.0, 0.0)),
                    1.5, 1.5)
    return Track("square", (gate(8, 0, 90), gate(8, 12, 180), gate(-4, 12, -90),
                            gate(-4, 0, 0)), closed=True, laps=laps,
                 start=StartPose((-1.0, -2.0, 1.0), 0.0))


@pytest.mark.parametrize("observer", [False, True])
def test_the_third_lap_tracks_much_more_closely(observer: bool) -> None:
    """Three laps of a square at speed, the MPC with and without its observer: the learned
    reference takes the third lap's position RMSE well below the first's and below the same
    lap's without learning (the goal's 50 % is measured on the published tracks in
    ``benchmarks/bench_robust.py``; here the first lap's take-off segment, which teaches
    nothing, is a quarter of the track)."""
    racer = get_vehicle("racer")
    track = _square(3)
    traj = plan_trajectory(track, PlannerOptions(hover=True), TimingSpec(mode="limits"),
                           limits=racer.limits).trajectory
    laps = {}
    for ilc in (None, ILCConfig()):
        sim = Simulation(track, traj, racer,
                         MPCController(racer, MPCConfig(disturbance_observer=observer)),
                         SimConfig(log=False), np.random.default_rng(0), ilc=ilc)
        m = sim.run().metrics
        assert m["outcome"] == "finished", m
        laps[ilc is not None] = m["lap_rmse_position_m"]
    plain, learned = laps[False], laps[True]
    assert len(plain) == len(learned) == 3 and all(x is not None for x in plain + learned)
    assert learned[0] == pytest.approx(plain[0], rel=1e-9)  # nothing learned yet
    assert learned[2] <= 0.6 * learned[0], learned
    assert learned[2] < 0.6 * plain[2], (learned, plain)


def test_a_single_lap_has_one_rmse_and_learning_is_off() -> None:
    racer = get_vehicle("racer")
    track = _square(1)
    traj = plan_trajectory(track, timing=TimingSpec(mode="limits"),
                           limits=racer.limits).trajectory
    sim = Simulation(track, traj, racer, LQRController(racer), SimConfig(log=False),
                     ilc=ILCConfig())
    m = sim.run().metrics
    assert sim.learner is None
    assert m["lap_rmse_position_m"] == [pytest.approx(m["rmse_position_m"], rel=1e-9)]


def test_the_lqr_learns_in_its_compiled_batches_as_step_by_step() -> None:
    """The LQR flies ``run()``'s periods in compiled batches: the learning must reach them
    (it once did nothing there, every lap's RMSE the same with and without it), and the
    batches learn exactly what the same flight stepped period by period learns."""
    racer = get_vehicle("racer")
    track = _square(3)
    traj = plan_trajectory(track, PlannerOptions(hover=True), TimingSpec(mode="limits"),
                           limits=racer.limits).trajectory

    def sim(ilc: ILCConfig | None) -> Simulation:
        return Simulation(track, traj, racer, LQRController(racer), SimConfig(log=False),
                          np.random.default_rng(0), ilc=ilc)

    plain = sim(None).run().metrics["lap_rmse_position_m"]
    batched = sim(ILCConfig()).run().metrics
    stepped = sim(ILCConfig())
    while not stepped.done:
        stepped.step()
    by_step = stepped.result(1.0).metrics["lap_rmse_position_m"]
    learned = batched["lap_rmse_position_m"]
    assert batched["outcome"] == "finished", batched
    assert isinstance(plain, list) and isinstance(learned, list) and isinstance(by_step, list)
    assert learned[0] == pytest.approx(plain[0], rel=1e-9)  # nothing learned yet
    assert learned[2] < 0.7 * plain[2], (learned, plain)
    assert learned[1] < plain[1], (learned, plain)
    assert learned == pytest.approx(by_step, rel=1e-6), (learned, by_step)
