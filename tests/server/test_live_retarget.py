"""The live flight across re-targets (issue 15): the position error is the controller's, the
flight's clock and lap times are the time flown.

Without the thread (``run=False``) the flight is stepped here and re-targeted at once, as the
designer's editor does on every edit; the thread's own clock is driven by a fake clock
(deterministic), as in test_live_controls.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from itertools import pairwise
from typing import Any

import numpy as np
import pytest

from trackdesigner.app.flight import FlightSpec, plan_flight
from trackdesigner.core.track.edits import set_gate
from trackdesigner.io.builtin import default_track
from trackdesigner.server.api.live import LiveSession, flight_message

from .test_live import _NoStore, live_threads
from .test_live_controls import FakeClock, Recording, settle_at

EDIT_ZS = (4.3, 4.6, 4.9, 5.2, 5.5)  # the selected gate's height, five quick numeric edits
SETTLED_M = 0.05  # the MPC's tracking error some time after the edits


@pytest.fixture
def sessions() -> Iterator[list[LiveSession]]:
    """Sessions to stop at the end (also when a test fails)."""
    started: list[LiveSession] = []
    yield started
    for s in started:
        s.stop()
    assert live_threads() == []


def _fly_to(live: LiveSession, t_s: float) -> None:
    while live.current().sim.t < t_s - 1e-9:
        live.current().sim.step()


def _error_to_the_controllers_reference(live: LiveSession) -> tuple[dict[str, Any], float,
                                                                    float]:
    """One step; the message after it, the distance of the reported reference from the one the
    MPC aimed the state at (its horizon's first row: the reference at the current time) and
    the error to that reference."""
    flight = live.current()
    out = flight.sim.step()
    msg = flight_message(flight, out)
    target = np.asarray(out.reference_horizon[0])
    pos = np.asarray(msg["position"])
    off = float(np.linalg.norm(np.asarray(msg["reference_position"]) - target))
    return msg, off, float(np.linalg.norm(pos - target))


@pytest.mark.parametrize("gate", [0, 2])
def test_the_error_after_quick_edits_is_the_controllers(gate: int) -> None:
    """Built-in track, default spec (MPC), ~7 s flown, five quick edits of a gate's height:
    the reported reference is the one the MPC tracks, the error its real tracking error."""
    track = default_track()
    spec = FlightSpec()
    live = LiveSession(track=track, spec=spec, run=False)
    _fly_to(live, 7.0)
    position = list(track.gates[gate].position)
    reported = []
    for z in EDIT_ZS:
        position[2] = z
        old = live.current().sim
        tracked_next = old.reference_rows(old.k, 1)[0][0]  # the old flight's next reference
        live.retarget(plan_flight(set_gate(track, gate, position=position), spec))
        snap = live.latest()  # published by the re-target: the blend starts at that reference
        assert snap is not None and live.current().sim is not old
        assert np.allclose(snap.data["reference_position"], tracked_next, atol=2e-5)
        msg, off, err = _error_to_the_controllers_reference(live)
        assert off < 1e-4, (msg["t"], off)
        assert msg["position_error_m"] == pytest.approx(err, abs=2e-5)
        reported.append(msg["position_error_m"])
    assert live.current().number == 1  # re-timed each time, never restarted
    for _ in range(60):  # 3 s on the edited plan
        msg, off, err = _error_to_the_controllers_reference(live)
        assert off < 1e-4, (msg["t"], off)
        assert msg["position_error_m"] == pytest.approx(err, abs=2e-5)
        reported.append(msg["position_error_m"])
    print(f"gate {gate}: reported error max {max(reported):.4f} m, "
          f"last 2 s max {max(reported[-40:]):.4f} m")
    assert max(reported[-40:]) < SETTLED_M


def test_a_speed_change_keeps_the_flights_clock_and_lap_times() -> None:
    """8 -> 11 m/s (constant speed) at 15.5 s: t goes on from 15.5 s (the plan's own time,
    ``plan_t``, jumps back), the lap time and the referee's are the time flown."""
    track = default_track()
    spec = FlightSpec(timing_mode="speed", speed_mps=8.0)
    live = LiveSession(track=track, spec=spec, run=False)
    _fly_to(live, 15.5)
    dt = live.current().sim.controller.dt_s
    before = live.latest()
    assert before is not None
    t_switch = live.current().sim.t
    passed = live.current().sim.referee.passage_times_s
    live.retarget(plan_flight(track, replace(spec, speed_mps=11.0)))
    after = live.latest()
    assert after is not None
    data = after.data
    assert data["t"] == pytest.approx(t_switch, abs=1e-5) and data["flight"] == 1
    assert data["plan_t"] < t_switch - 3.0  # 11 m/s: there 4 s earlier
    assert set(before.data) <= set(data)  # every key stays
    sim = live.current().sim
    assert sim.referee.passage_times_s == passed
    flown = t_switch
    last_t = data["t"]
    while not sim.done:
        out = sim.step()
        flown += dt
        msg = flight_message(live.current(), out)
        assert msg["t"] == pytest.approx(flown, abs=1e-5) and msg["t"] > last_t
        last_t = msg["t"]
    r = sim.referee
    assert r.finished and not r.crashed
    laps = msg["lap_times_s"]
    assert len(laps) == 1 and flown - dt - 1e-5 <= laps[0] <= flown + 1e-5
    assert r.lap_times_s[0] == pytest.approx(laps[0], abs=1e-5)
    assert flown > sim.traj.duration_s + 3.0  # flown: much longer than the 11 m/s plan
    print(f"speed 8 -> 11 m/s at {t_switch:.2f} s: plan_t {data['plan_t']:.2f} s, "
          f"finished at t = {flown:.2f} s, lap {laps[0]:.2f} s")


def test_t_is_monotonic_across_many_retargets() -> None:
    """Speed changes back and forth, each after a few steps: t and the passage times only
    ever go forward; the plan's time moves with the plan."""
    track = default_track()
    spec = FlightSpec(timing_mode="speed", speed_mps=8.0)
    plans = [plan_flight(track, replace(spec, speed_mps=v)) for v in (8.0, 11.0, 6.0)]
    live = LiveSession(track=track, spec=spec, run=False)
    _fly_to(live, 3.0)
    last_t, plan_ts = live.current().sim.t, []
    for i in range(24):
        live.retarget(plans[(i + 1) % 3])
        snap = live.latest()
        assert snap is not None
        data = snap.data
        assert data["t"] == pytest.approx(last_t, abs=1e-5)
        plan_ts.append(data["plan_t"])
        for _ in range(4):
            live.current().sim.step()
        sim = live.current().sim
        assert sim.t > last_t
        last_t = sim.t
        times = sim.referee.passage_times_s
        assert all(b > a for a, b in pairwise(times))
        assert not times or times[-1] <= sim.t
    assert live.current().number == 1
    assert last_t == pytest.approx(3.0 + 24 * 4 * live.current().sim.controller.dt_s)
    assert max(np.diff(plan_ts)) > 0.5 and min(np.diff(plan_ts)) < -0.5  # plan time jumps


def test_the_thread_keeps_the_flights_clock_across_a_retarget(
        sessions: list[LiveSession]) -> None:
    """With the thread (a fake wall clock): after a faster plan the flight's t goes on with
    the wall clock from where it was, every published t is monotonic."""
    clock = FakeClock()
    spec = FlightSpec(timing_mode="speed", speed_mps=8.0)
    track = default_track()
    live = Recording(_NoStore(), clock=clock, track=track, spec=spec)
    sessions.append(live)
    live.start()
    live.pause()
    live.resume()  # anchored at the fake clock's now
    t = 0.0
    for _ in range(6):
        clock.advance(0.5)
        t += 0.5
        settle_at(live, t)
    live.retarget(plan_flight(track, replace(spec, speed_mps=11.0)))  # the thread applies it
    for _ in range(4):
        clock.advance(0.5)
        t += 0.5
        settle_at(live, t)
    assert live.retargets == 1 and live.current().number == 1
    assert live.current().sim.plan_time_s < t - 0.5
    ts = [m["t"] for m in live.published]
    assert all(b >= a for a, b in pairwise(ts)), ts
    assert ts[-1] == pytest.approx(live.stats()["t"], abs=1e-5)


@pytest.mark.parametrize("ending", ["done", "failed"])
def test_a_retarget_of_an_ended_flight_is_a_new_flight(ending: str) -> None:
    """An edit after the flight ended (before its restart) starts the new plan from t = 0:
    that is a new flight (number + 1), so a client never sees one flight's clock go back
    (the designer's browser test saw flight 2 at 30.5 s, done, then flight 2 at 0.05 s)."""
    track = default_track()
    spec = FlightSpec(timing_mode="speed", speed_mps=8.0)
    live = LiveSession(track=track, spec=spec, run=False)
    _fly_to(live, 1.0)
    flight = live.current()
    if ending == "done":
        flight.sim.k = flight.sim.n_outer_max
        assert flight.sim.done
    else:
        flight.failed = True
    live.retarget(plan_flight(track, replace(spec, speed_mps=11.0)))
    new = live.current()
    assert new is not flight and new.sim.t == 0.0
    assert new.number == flight.number + 1
    assert live.latest().data["flight"] == new.number and live.latest().data["t"] == 0.0
