"""The live flight: one thread flies the live track in real time and publishes snapshots.

:class:`LiveSession` owns ONE thread (``start``/``stop``). It advances
:meth:`Simulation.step` so simulated time follows the wall clock, and after every step it
publishes the latest state as an immutable :class:`Snapshot` (the message text is serialised
once, here). Subscribers (the ``/live/stream`` websockets) only read the latest snapshot at
their own rate: the thread never waits for them. When the flight finishes or crashes it
restarts from the start after ``restart_delay_s`` (a continuous demo).

``switch`` (``PUT /live``) re-plans in the caller's thread and swaps the flight in; a planner
error propagates and the previous flight keeps flying. With ``run=False`` no thread starts;
the state is the current flight's start.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from ..builtin import default_track
from ..core import dynamics as dyn
from ..core.lqr import ControlOutput, LQRController
from ..core.mpc import MPCController
from ..core.sim import Simulation
from ..core.track import Track
from .jobs import FlightSpec, Plan, build_controller, new_simulation, plan_flight

log = logging.getLogger(__name__)

RESTART_DELAY_S = 1.0
MAX_CATCHUP_S = 1.0  # further behind the wall clock (a stalled machine): skip ahead, no burst
DECIMALS = 5
JOIN_TIMEOUT_S = 5.0


@dataclass(frozen=True, eq=False)
class Snapshot:
    """One published state: ``data`` (read-only) and its JSON ``text`` (the stream message)."""

    seq: int
    data: Mapping[str, Any]
    text: str


@dataclass(eq=False)
class _Flight:
    """The live flight: what is flown and the simulation flying it (stepped by the thread)."""

    track_id: str | None
    plan: Plan
    controller: LQRController | MPCController
    sim: Simulation
    number: int  # 1 for the first flight; +1 per restart or switch
    failed: bool = False


def _vec(a: Any) -> tuple[Any, ...]:
    """A rounded float tuple (nested for 2-D), non-finite entries as None."""
    arr = np.asarray(a, dtype=float)
    if arr.size == 0:
        return ()
    out = np.round(arr, DECIMALS)
    if np.isfinite(out).all():
        rows = out.tolist()
    else:
        rows = np.where(np.isfinite(out), out, np.nan).tolist()
        rows = _none_for_nan(rows)
    return tuple(tuple(r) for r in rows) if arr.ndim == 2 else tuple(rows)


def _none_for_nan(v: Any) -> Any:
    if isinstance(v, list):
        return [_none_for_nan(x) for x in v]
    return None if v != v else v


def _num(x: float) -> float | None:
    return round(float(x), DECIMALS) if np.isfinite(x) else None


def flight_message(flight: _Flight, out: ControlOutput | None) -> dict[str, Any]:
    """The ``/live/stream`` message of the flight's current state."""
    sim, track = flight.sim, flight.plan.track
    x, ref = sim.x, sim.sampler.sample(sim.t)[0][0]
    r = sim.referee
    n_gates = len(track.gates)
    lap = min(r.gates_passed // n_gates, track.laps - 1) + 1
    empty: tuple[Any, ...] = ()
    return {
        "t": _num(sim.t),
        "position": _vec(x[dyn.POS:dyn.POS + 3]),
        "velocity": _vec(x[dyn.VEL:dyn.VEL + 3]),
        "attitude_wxyz": _vec(x[dyn.QUAT:dyn.QUAT + 4]),
        "reference_position": _vec(ref),
        "predicted": _vec(out.predicted) if out is not None else empty,
        "reference_horizon": _vec(out.reference_horizon) if out is not None else empty,
        "gates_passed": r.gates_passed,
        "gates_total": r.gates_total,
        "lap": lap,
        "laps": track.laps,
        "lap_times_s": tuple(_num(v) for v in r.lap_times_s),
        "crashed": r.crashed,
        "crash_reason": r.crash_reason.value if r.crash_reason is not None else None,
        "finished": r.finished,
        "done": sim.done or flight.failed,
        "track_id": flight.track_id,
        "track_name": track.name,
        "controller": flight.controller.name,
        "flight": flight.number,
    }


class LiveSession:
    """The live flight (one thread) and its latest snapshot."""

    def __init__(self, store: Any, *, rate_hz: float = 30.0, run: bool = True,
                 restart_delay_s: float = RESTART_DELAY_S,
                 max_catchup_s: float = MAX_CATCHUP_S) -> None:
        if not (np.isfinite(rate_hz) and 1.0 <= rate_hz <= 1000.0):
            raise ValueError(f"live rate must be 1-1000 Hz, got {rate_hz}")
        self.store = store
        self.rate_hz = float(rate_hz)
        self.run = run
        self.restart_delay_s = restart_delay_s
        self.max_catchup_s = max_catchup_s
        self._lock = threading.Lock()  # the flight and snapshot swap
        self._switch_lock = threading.Lock()  # one PUT at a time
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._seq = 0
        self._subscribers = 0
        self._steps = 0
        self._dropped_s = 0.0
        self._builtin: Track = default_track()
        self._flight = self._new_flight(None, self._builtin, FlightSpec(), 1)
        self._snapshot = self._make_snapshot(self._flight, None)

    # -- lifecycle --

    def start(self) -> None:
        """Start the live thread (with ``run``; at most one)."""
        if not self.run or (self._thread is not None and self._thread.is_alive()):
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="trackdesigner-live",
                                        daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """End the thread promptly (it waits on an Event) and join it."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(JOIN_TIMEOUT_S)
            if self._thread.is_alive():
                log.warning("the live flight thread did not stop within %s s", JOIN_TIMEOUT_S)
            self._thread = None

    @property
    def running(self) -> bool:
        t = self._thread
        return t is not None and t.is_alive() and not self._stop.is_set()

    # -- what the routes read --

    def latest(self) -> Snapshot | None:
        """The latest snapshot (lock-free: one reference read)."""
        return self._snapshot

    def status(self) -> dict[str, Any]:
        """The ``GET /live`` body."""
        with self._lock:
            flight, snap = self._flight, self._snapshot
        spec = flight.plan.spec.to_dict()
        return {"track_id": flight.track_id, "track_name": flight.plan.track.name, **spec,
                "running": self.running, "rate_hz": self.rate_hz, "flight": flight.number,
                "state": json.loads(snap.text) if snap is not None else None}

    def stats(self) -> dict[str, Any]:
        """Counters for monitoring and tests."""
        with self._lock:
            return {"flight": self._flight.number, "t": self._flight.sim.t, "steps": self._steps,
                    "dropped_s": self._dropped_s, "subscribers": self._subscribers,
                    "seq": self._seq}

    def subscribe(self) -> None:
        with self._lock:
            self._subscribers += 1

    def unsubscribe(self) -> None:
        with self._lock:
            self._subscribers -= 1

    # -- PUT /live --

    def switch(self, track_id: str | None, spec: FlightSpec) -> dict[str, Any]:
        """Fly ``track_id`` (None: the built-in track) with ``spec`` from the start.

        NotFound for an unknown id, TrackDesignerError when planning fails; either way the
        current flight goes on unchanged.
        """
        track = self._builtin if track_id is None else self.store.get(track_id)
        with self._switch_lock:
            flight = self._new_flight(track_id, track, spec, 0)
            with self._lock:
                flight.number = self._flight.number + 1
                self._flight = flight
                self._publish_locked(flight, None)
            self._wake.set()
        return self.status()

    # -- the thread --

    def _new_flight(self, track_id: str | None, track: Track, spec: FlightSpec,
                    number: int) -> _Flight:
        plan = plan_flight(track, spec)
        controller = build_controller(plan.vehicle, spec)
        sim = new_simulation(plan, log_flight=False, controller=controller)
        return _Flight(track_id, plan, controller, sim, number)

    def _make_snapshot(self, flight: _Flight, out: ControlOutput | None,
                       data: dict[str, Any] | None = None) -> Snapshot:
        self._seq += 1
        data = flight_message(flight, out) if data is None else data
        data["seq"] = self._seq
        return Snapshot(self._seq, MappingProxyType(data), json.dumps(data))

    def _publish_locked(self, flight: _Flight, out: ControlOutput | None,
                        data: dict[str, Any] | None = None) -> None:
        self._snapshot = self._make_snapshot(flight, out, data)

    def _publish(self, flight: _Flight, out: ControlOutput | None) -> None:
        """Publish ``flight``'s state unless a switch replaced it meanwhile."""
        data = flight_message(flight, out)  # built outside the lock
        with self._lock:
            if self._flight is flight:
                self._publish_locked(flight, out, data)

    def _restart(self, flight: _Flight) -> None:
        """The same flight again from the start (unless switched meanwhile)."""
        sim = new_simulation(flight.plan, log_flight=False, controller=flight.controller)
        with self._lock:
            if self._flight is not flight:
                return
            new = _Flight(flight.track_id, flight.plan, flight.controller, sim,
                          flight.number + 1)
            self._flight = new
            self._publish_locked(new, None)

    def _sleep(self, seconds: float) -> bool:
        """Wait up to ``seconds``; True if woken (stop or switch)."""
        woken = self._wake.wait(max(0.0, seconds))
        if woken:
            self._wake.clear()
        return woken

    def _loop(self) -> None:
        flight: _Flight | None = None
        anchor = 0.0  # wall clock (monotonic) at simulated t = 0
        while not self._stop.is_set():
            current = self._flight
            if current is not flight:
                flight = current
                anchor = time.monotonic() - flight.sim.t
            sim = flight.sim
            dt = sim.controller.dt_s
            if sim.done or flight.failed:
                if not self._sleep(self.restart_delay_s) and not self._stop.is_set():
                    self._restart(flight)
                continue
            now = time.monotonic()
            behind = now - anchor - sim.t - dt
            if behind > self.max_catchup_s:  # the machine stalled: skip ahead
                anchor += behind
                with self._lock:
                    self._dropped_s += behind
            out, steps = None, 0
            while not sim.done and time.monotonic() - anchor >= sim.t + dt:
                try:
                    out = sim.step()
                except Exception:  # a numerical failure: restart this flight
                    log.exception("the live flight failed at t = %.2f s", sim.t)
                    flight.failed = True
                    break
                steps += 1
                if self._stop.is_set() or self._flight is not flight:
                    break
            if steps:
                with self._lock:
                    self._steps += steps
                self._publish(flight, out)
            self._sleep(anchor + sim.t + dt - time.monotonic())
