"""The live flight's clock: pause/resume, the time scale, reset, the extra stream keys and the
REST routes (POST /live/pause|resume|reset, PATCH /live).

Time-scale and re-anchoring checks drive the flight thread with a fake clock (deterministic:
the simulated time it reaches is exact to one controller step); only a loose ratio check and
the pause check use the real clock.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from trackdesigner.core.vehicle.params import GRAVITY_MPS2
from trackdesigner.server.api.live import (
    MAX_TIME_SCALE,
    MIN_TIME_SCALE,
    LiveSession,
    flight_message,
)

from .test_live import STREAM_KEYS, _NoStore, live_threads

NEW_KEYS = {"paused", "time_scale", "speed_mps", "position_error_m", "thrust_n"}
TIMEOUT_S = 60.0  # generous: a loaded 2-core machine


class FakeClock:
    """A wall clock that moves only when told to."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds


class Recording(LiveSession):
    """Keeps every published message."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.published: list[dict[str, Any]] = []
        super().__init__(*args, **kwargs)

    def _publish_locked(self, flight: Any, out: Any, data: dict[str, Any] | None = None) -> None:
        super()._publish_locked(flight, out, data)
        self.published.append(dict(self._snapshot.data))


@pytest.fixture
def stopper() -> Iterator[list[LiveSession]]:
    """Sessions to stop at the end (also when a test fails)."""
    sessions: list[LiveSession] = []
    yield sessions
    for s in sessions:
        s.stop()
    assert live_threads() == []


def wait_until(cond: Any, what: str, timeout_s: float = TIMEOUT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, what
        time.sleep(0.005)


def dt_of(live: LiveSession) -> float:
    return live._flight.sim.controller.dt_s


def settle_at(live: LiveSession, expected: float) -> float:
    """Wait until the (fake-clock) flight reached simulated time ``expected`` and check it
    went no further: the last step starts at most one step before ``expected``."""
    dt = dt_of(live)
    wait_until(lambda: live.stats()["t"] >= expected - dt - 1e-9, f"t never reached {expected}")
    time.sleep(0.05)  # a step too many would show now (the fake clock stands still)
    t = live.stats()["t"]
    assert expected - dt - 1e-9 <= t <= expected + 1e-9, (t, expected)
    return t


def fake_clock_session(stopper: list[LiveSession], **kwargs: Any) -> tuple[LiveSession,
                                                                           FakeClock]:
    clock = FakeClock()
    live = LiveSession(_NoStore(), clock=clock, **kwargs)
    stopper.append(live)
    live.start()
    live.pause()
    live.resume()  # anchored at the fake clock's now, in this thread
    return live, clock


# --- the time scale -------------------------------------------------------------------------

def test_time_scale_advances_simulated_time_by_the_scale(stopper: list[LiveSession]) -> None:
    live, clock = fake_clock_session(stopper)
    assert live.time_scale == 1.0 and live.status()["time_scale"] == 1.0
    live.set_time_scale(4.0)
    assert live.time_scale == 4.0 and live.latest().data["time_scale"] == 4.0
    for k in range(1, 5):
        clock.advance(0.25)  # 0.25 wall s each: 1 simulated s each
        settle_at(live, 1.0 * k)
    assert live.stats()["dropped_s"] == 0.0
    assert live.latest().data["time_scale"] == 4.0


def test_changing_the_scale_mid_flight_does_not_jump(stopper: list[LiveSession]) -> None:
    live, clock = fake_clock_session(stopper)
    clock.advance(0.5)
    t0 = settle_at(live, 0.5)
    live.set_time_scale(4.0)  # re-anchored at (now, 0.5): not 4 x the 0.5 s flown so far
    time.sleep(0.05)
    assert live.stats()["t"] == t0
    clock.advance(0.25)
    t1 = settle_at(live, 1.5)
    live.set_time_scale(0.5)
    clock.advance(1.0)
    settle_at(live, 2.0)
    assert t1 < 2.0 and live.stats()["dropped_s"] == 0.0


def test_max_catchup_is_wall_clock_seconds(stopper: list[LiveSession]) -> None:
    live, clock = fake_clock_session(stopper, max_catchup_s=0.5)
    live.set_time_scale(4.0)
    clock.advance(0.4)  # 0.4 wall s behind (1.6 simulated s): within the catch-up, flown
    settle_at(live, 1.6)
    assert live.stats()["dropped_s"] == 0.0
    t0 = live.stats()["t"]
    clock.advance(2.0)  # 2 wall s behind: a stall, skipped (no burst of 8 simulated s)
    dt = dt_of(live)
    wait_until(lambda: live.stats()["dropped_s"] > 0.0, "the stall was not skipped")
    time.sleep(0.05)
    assert live.stats()["t"] <= t0 + 2 * dt + 1e-9
    assert live.stats()["dropped_s"] == pytest.approx(2.0, abs=0.1)


def test_time_scale_in_real_time_loose_ratio(stopper: list[LiveSession]) -> None:
    live = LiveSession(_NoStore())
    stopper.append(live)
    live.set_time_scale(4.0)
    live.start()
    wait_until(lambda: live.stats()["t"] > 0.2, "the flight did not start")
    w0, t0 = time.monotonic(), live.stats()["t"]
    time.sleep(1.0)
    w1, t1 = time.monotonic(), live.stats()["t"]
    ratio = (t1 - t0) / (w1 - w0)
    assert 2.0 <= ratio <= 6.0, ratio


@pytest.mark.parametrize("scale", [0, 0.0, 0.01, -1.0, 20.5, 100, math.nan, math.inf, -math.inf,
                                   "abc", None, True, [1.0]])
def test_bad_time_scales_raise(scale: Any) -> None:
    live = LiveSession(_NoStore(), run=False)
    with pytest.raises(ValueError, match=r"0\.05-20"):
        live.set_time_scale(scale)
    assert live.time_scale == 1.0


def test_time_scale_bounds_are_accepted() -> None:
    live = LiveSession(_NoStore(), run=False)
    for scale in (MIN_TIME_SCALE, MAX_TIME_SCALE, 1, "2.5"):
        live.set_time_scale(scale)  # type: ignore[arg-type]
        assert live.time_scale == float(scale)


# --- pause and resume -----------------------------------------------------------------------

def test_pause_freezes_and_resume_continues_without_a_jump(stopper: list[LiveSession]) -> None:
    live = Recording(_NoStore(), max_catchup_s=30.0)  # a missing re-anchor would burst
    stopper.append(live)
    live.start()
    wait_until(lambda: live.stats()["t"] > 0.3, "the flight did not start")
    live.pause()
    assert live.paused and live.status()["paused"] is True
    frozen = live.stats()
    msg = live.latest().data
    assert msg["paused"] is True and msg["t"] == pytest.approx(frozen["t"])
    cpu0 = time.process_time()
    time.sleep(0.6)
    cpu = time.process_time() - cpu0
    now = live.stats()
    assert now["t"] == frozen["t"] and now["steps"] == frozen["steps"]
    assert now["seq"] == frozen["seq"]  # nothing published while paused
    assert cpu < 0.3, f"the paused thread spins ({cpu:.2f} s CPU in 0.6 s)"
    n = len(live.published)
    live.resume()
    assert not live.paused
    wait_until(lambda: any(m["t"] > frozen["t"] for m in live.published[n:]),
               "the flight did not continue")
    after = live.published[n:]
    assert after[0]["paused"] is False and after[0]["t"] == pytest.approx(frozen["t"])
    first_step = next(m for m in after if m["t"] > frozen["t"])
    # continues from the paused t: not 0.6 s (the pause) further on
    assert first_step["t"] - frozen["t"] < 0.3, (first_step["t"], frozen["t"])
    assert live.stats()["flight"] == frozen["flight"]


def test_resume_reanchors_after_a_long_pause(stopper: list[LiveSession]) -> None:
    live, clock = fake_clock_session(stopper, max_catchup_s=100.0)
    clock.advance(0.5)
    t0 = settle_at(live, 0.5)
    live.pause()
    clock.advance(10.0)  # paused for 10 s
    time.sleep(0.05)
    assert live.stats()["t"] == t0
    live.resume()
    time.sleep(0.05)
    assert live.stats()["t"] == t0  # no catch-up of the paused 10 s
    clock.advance(0.25)
    settle_at(live, t0 + 0.25)
    assert live.stats()["dropped_s"] == 0.0


def test_pause_resume_are_idempotent_and_stop_wakes_a_paused_thread(
        stopper: list[LiveSession]) -> None:
    live = LiveSession(_NoStore())
    stopper.append(live)
    live.start()
    live.pause()
    seq = live.stats()["seq"]
    live.pause()  # no-op: nothing republished
    assert live.stats()["seq"] == seq and live.paused
    live.stop()
    assert not live.running and live_threads() == []
    live.resume()
    live.resume()
    assert not live.paused


def test_switch_while_paused_stays_paused_at_the_start() -> None:
    live = LiveSession(_NoStore(), run=False)
    live.pause()
    status = live.switch(None, live._flight.plan.spec)
    assert status["paused"] is True and status["state"]["paused"] is True
    assert status["state"]["t"] == 0.0


# --- reset ----------------------------------------------------------------------------------

def test_reset_without_the_thread() -> None:
    live = LiveSession(_NoStore(), run=False)
    for _ in range(10):
        live._flight.sim.step()
    old = live._flight
    assert old.sim.t > 0.4
    live.reset()
    new = live._flight
    assert new is not old and new.number == old.number + 1
    assert new.sim.t == 0.0 and new.plan is old.plan and new.controller is old.controller
    assert live.latest().data["t"] == 0.0 and live.latest().data["flight"] == new.number
    assert live.status()["flight"] == new.number and not live.running


def test_reset_of_a_failed_or_finished_flight() -> None:
    live = LiveSession(_NoStore(), run=False)
    live._flight.failed = True
    live.reset()
    assert not live._flight.failed and live._flight.number == 2
    live._flight.sim.k = live._flight.sim.n_outer_max
    assert live.latest().data["done"] is False  # (published before the flight ended)
    live.reset()
    assert not live._flight.sim.done and live._flight.number == 3
    assert live.latest().data["done"] is False and live.latest().data["t"] == 0.0


def test_reset_while_running_paused_and_done(stopper: list[LiveSession]) -> None:
    live = LiveSession(_NoStore(), restart_delay_s=60.0)
    stopper.append(live)
    live.start()
    wait_until(lambda: live.stats()["t"] > 0.3, "the flight did not start")
    n = live.stats()["flight"]
    live.reset()
    assert live.stats()["flight"] == n + 1 and live.latest().data["t"] == 0.0
    assert live.stats()["t"] < 0.3
    wait_until(lambda: live.stats()["t"] > 0.1, "the reset flight did not fly")
    live.pause()  # reset while paused: at the start, still paused
    live.reset()
    assert live.stats()["flight"] == n + 2 and live.paused
    time.sleep(0.2)
    assert live.stats()["t"] == 0.0 and live.latest().data["paused"] is True
    live.resume()
    wait_until(lambda: live.stats()["t"] > 0.1, "the flight did not resume")
    live.pause()
    live._flight.sim.k = live._flight.sim.n_outer_max  # over: a 60 s restart delay
    live.resume()
    time.sleep(0.1)
    assert live.stats()["flight"] == n + 2
    live.reset()  # no waiting for the delay
    assert live.stats()["flight"] == n + 3
    wait_until(lambda: live.stats()["t"] > 0.1, "the reset flight did not fly")


def test_reset_of_a_flight_of_another_home_track() -> None:
    flight = LiveSession(_NoStore(), track=LiveSession(run=False).current().plan.track,
                         run=False)
    for _ in range(5):
        flight.current().sim.step()
    old = flight.current()
    flight.reset()
    new = flight.current()
    assert new.number == old.number + 1 and new.sim.t == 0.0 and new.plan is old.plan
    assert flight.latest().data["flight"] == new.number


# --- the stream message ---------------------------------------------------------------------

def test_message_keys_are_present_and_sensible() -> None:
    live = LiveSession(_NoStore(), run=False)
    vehicle = live._flight.plan.vehicle
    msg = dict(live.latest().data)
    assert STREAM_KEYS | NEW_KEYS <= set(msg)
    assert msg["paused"] is False and msg["time_scale"] == 1.0
    # the start: hovering on the reference
    assert msg["thrust_n"] == pytest.approx(vehicle.mass_kg * GRAVITY_MPS2, rel=0.02)
    assert msg["position_error_m"] < 0.05 and msg["speed_mps"] == pytest.approx(0.0, abs=1e-6)
    sim = live._flight.sim
    out = None
    for _ in range(20):  # a second into the race
        out = sim.step()
    msg = flight_message(live._flight, out, paused=True, time_scale=2.0)
    assert msg["paused"] is True and msg["time_scale"] == 2.0
    assert msg["speed_mps"] > 1.0
    assert msg["speed_mps"] == pytest.approx(float(np.linalg.norm(msg["velocity"])), abs=1e-4)
    err = float(np.linalg.norm(np.subtract(msg["position"], msg["reference_position"])))
    assert msg["position_error_m"] == pytest.approx(err, abs=1e-4)
    assert msg["position_error_m"] < 1.0  # the MPC follows
    assert vehicle.min_thrust_n <= msg["thrust_n"] <= vehicle.max_thrust_n
    assert msg["thrust_n"] > 0.3 * vehicle.weight_n


# --- REST -----------------------------------------------------------------------------------

def test_rest_pause_resume_reset(client: TestClient) -> None:
    body = client.get("/live").json()
    assert body["paused"] is False and body["time_scale"] == 1.0
    assert body["state"]["paused"] is False
    r = client.post("/live/pause")
    assert r.status_code == 200, r.text
    assert r.json()["paused"] is True and r.json()["state"]["paused"] is True
    assert client.get("/live").json()["paused"] is True
    r = client.post("/live/resume")
    assert r.status_code == 200 and r.json()["paused"] is False
    assert r.json()["state"]["paused"] is False
    r = client.post("/live/reset")
    assert r.status_code == 200, r.text
    assert r.json()["flight"] == body["flight"] + 1 and r.json()["state"]["t"] == 0.0
    assert r.json()["state"]["flight"] == body["flight"] + 1
    paths = client.get("/openapi.json").json()["paths"]
    assert {"post"} <= set(paths["/live/pause"]) and "patch" in paths["/live"]


def test_rest_patch_live(client: TestClient) -> None:
    r = client.patch("/live", json={"time_scale": 2.5})
    assert r.status_code == 200, r.text
    assert r.json()["time_scale"] == 2.5 and r.json()["state"]["time_scale"] == 2.5
    r = client.patch("/live", json={"time_scale": 4, "paused": True})
    assert r.status_code == 200 and r.json()["time_scale"] == 4.0 and r.json()["paused"] is True
    r = client.patch("/live", json={})
    assert r.status_code == 200 and r.json()["time_scale"] == 4.0 and r.json()["paused"] is True
    r = client.patch("/live", json={"paused": False, "time_scale": None})
    assert r.status_code == 200 and r.json()["paused"] is False
    assert r.json()["time_scale"] == 4.0


@pytest.mark.parametrize(("body", "field"), [
    ({"time_scale": 0}, "time_scale"), ({"time_scale": 100}, "time_scale"),
    ({"time_scale": "abc"}, "time_scale"), ({"time_scale": 0.01}, "time_scale"),
    ({"time_scale": -2}, "time_scale"), ({"time_scale": True}, "time_scale"),
    ({"time_scale": [1]}, "time_scale"), ({"paused": "yes"}, "paused"),
    ({"paused": 1}, "paused"), ({"speed": 4}, "speed")])
def test_rest_patch_live_validation(client: TestClient, body: dict[str, Any],
                                    field: str) -> None:
    before = client.get("/live").json()
    r = client.patch("/live", json=body)
    assert r.status_code == 422, r.text
    assert any(d["loc"] == field for d in r.json()["detail"]), r.json()
    after = client.get("/live").json()
    assert after["time_scale"] == before["time_scale"] and after["paused"] == before["paused"]


def test_rest_pause_of_the_running_flight(live_client: TestClient) -> None:
    wait_until(lambda: live_client.get("/live").json()["state"]["t"] > 0.2,
               "the flight did not start")
    body = live_client.post("/live/pause").json()
    assert body["running"] is True and body["paused"] is True
    t = body["state"]["t"]
    time.sleep(0.3)
    assert live_client.get("/live").json()["state"]["t"] == t
    assert live_client.post("/live/resume").json()["paused"] is False
    wait_until(lambda: live_client.get("/live").json()["state"]["t"] > t,
               "the flight did not resume")


def test_controls_from_many_threads(stopper: list[LiveSession]) -> None:
    """Viser callbacks call the controls from its thread pool while the thread flies."""
    live = LiveSession(_NoStore(), restart_delay_s=0.05)
    stopper.append(live)
    live.start()
    errors: list[BaseException] = []

    def hammer(k: int) -> None:
        try:
            for j in range(15):
                op = (j + k) % 4
                if op == 0:
                    live.pause()
                elif op == 1:
                    live.resume()
                elif op == 2:
                    live.set_time_scale(1 + (j + k) % 5)
                else:
                    live.reset()
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=hammer, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(TIMEOUT_S)
    assert errors == [] and not any(t.is_alive() for t in threads)
    live.resume()
    live.set_time_scale(1.0)
    n = live.stats()["flight"]
    wait_until(lambda: live.stats()["t"] > 0.2, "the flight did not go on")
    assert live.running and live.stats()["flight"] == n and not live._flight.failed
