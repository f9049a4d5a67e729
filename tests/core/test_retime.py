"""Re-timing a flight onto another trajectory (:mod:`trackdesigner.core.sim.retime`): the
flight's clock runs on (the time flown, also for the referee), the reference's own time is
the new trajectory's (:attr:`Simulation.plan_time_s`)."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

from trackdesigner.core.control.lqr import LQRController
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.sim.retime import retime
from trackdesigner.core.sim.simulation import SimConfig, Simulation
from trackdesigner.core.vehicle.params import get_vehicle

from .helpers import curve_track

SLOW_MPS, FAST_MPS = 5.0, 8.0


def _sims() -> tuple[Simulation, Simulation, Simulation]:
    """A flight at SLOW_MPS after its second passage, and two fresh simulations of the same
    course at FAST_MPS (the same controller period, the same seed)."""
    racer = get_vehicle("racer")
    track = curve_track(5, radius=12.0, start=True)
    slow = plan_trajectory(track, timing=TimingSpec(speed_mps=SLOW_MPS)).trajectory
    fast = plan_trajectory(track, timing=TimingSpec(speed_mps=FAST_MPS)).trajectory
    cfg = SimConfig(log=False)

    def sim(traj: Trajectory) -> Simulation:
        return Simulation(track, traj, racer, LQRController(racer), cfg,
                          np.random.default_rng(3))

    old = sim(slow)
    while old.referee.gates_passed < 2:
        old.step()
        assert not old.done
    for _ in range(5):
        old.step()
    return old, sim(fast), sim(fast)


def test_a_faster_plan_keeps_the_flights_clock_and_the_reference() -> None:
    old, new, _ = _sims()
    dt = old.controller.dt_s
    t_flown, ref_old = old.t, old.reference_rows(old.k, 1)[0][0]
    passed = old.referee.passage_times_s
    retime(old, new)
    assert new.t == t_flown  # the time flown goes on, not the new plan's time
    # the reference the controller tracks is continuous (the old one's next row)
    assert np.linalg.norm(new.reference_rows(new.k, 1)[0][0] - ref_old) < 0.03
    assert new.plan_time_s < t_flown - 0.5  # the faster plan is there earlier
    assert 0.0 <= new.reference_offset_s < dt + 1e-12
    assert new.plan_time_s == pytest.approx(new.k * dt + new.reference_offset_s)
    assert np.array_equal(new.reference_position_m, new.reference_rows(new.k, 1)[0][0])
    assert new.referee.passage_times_s == passed
    for j in range(1, 4):
        new.step()
        assert new.t == pytest.approx(t_flown + j * dt, abs=1e-9)
        assert new.plan_time_s == pytest.approx(new.k * dt + new.reference_offset_s)


@pytest.mark.parametrize("how", ["stepped", "batched"])
def test_passages_after_a_retime_are_on_the_flights_clock(how: str) -> None:
    """Stepping (the live flight) and run()'s compiled LQR batches alike: the passages after
    the switch, the lap time and the finish are the time flown."""
    old, new, _ = _sims()
    dt = old.controller.dt_s
    t_switch = old.t
    retime(old, new)
    k_switch = new.k
    if how == "stepped":
        while not new.done:
            new.step()
    else:
        new.run()
    r = new.referee
    assert r.finished and not r.crashed
    flown = t_switch + (new.k - k_switch) * dt
    assert new.t == pytest.approx(flown, abs=1e-9)
    times = r.passage_times_s
    assert all(b > a for a, b in pairwise(times))
    assert times[2] > t_switch  # the first passage after the switch, on the flight's clock
    assert flown - dt - 1e-9 <= times[-1] <= flown + 1e-9  # the finish: the last period
    assert r.lap_times_s == pytest.approx((times[-1],))  # the lap as flown, from t = 0


def test_stepping_and_batches_agree_after_a_retime() -> None:
    old, a, b = _sims()
    retime(old, a)
    retime(old, b)
    a.run()
    while not b.done:
        b.step()
    assert a.referee.passage_times_s == b.referee.passage_times_s
    assert a.t == b.t and a.k == b.k


def test_same_course_tells_a_reorder_from_a_move_even_when_names_follow_the_place() -> None:
    """A flight continues after a gate is moved, and starts over after two gates swap places,
    also when the swap renumbers the names so they read in order again."""
    import dataclasses

    from trackdesigner.core.sim.retime import same_course
    from trackdesigner.io.builtin import default_track

    track = default_track()
    gates = list(track.gates)
    moved = dataclasses.replace(gates[4], position=(gates[4].position[0],
                                                    gates[4].position[1] + 0.5,
                                                    gates[4].position[2]))
    assert same_course(track, dataclasses.replace(track, gates=tuple(
        [*gates[:4], moved, *gates[5:]])))
    swapped = [*gates[:4], gates[5], gates[4], *gates[6:]]
    assert not same_course(track, dataclasses.replace(track, gates=tuple(swapped)))
    renumbered = [dataclasses.replace(g, name=o.name) for g, o in zip(swapped, gates,
                                                                       strict=True)]
    assert not same_course(track, dataclasses.replace(track, gates=tuple(renumbered)))
    assert not same_course(track, dataclasses.replace(track, laps=track.laps + 1))
