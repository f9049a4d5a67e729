"""The live flight: one thread flies the live track in real time and publishes snapshots.

:class:`LiveSession` owns ONE thread (``start``/``stop``). It advances
:meth:`Simulation.step` so simulated time follows the wall clock, and after every step it
publishes the latest state as an immutable :class:`Snapshot` (the message text is serialised
once, here). Subscribers (the ``/live/stream`` websockets) only read the latest snapshot at
their own rate: the thread never waits for them. When the flight finishes or crashes it
restarts from the start after ``restart_delay_s`` (a continuous demo).

``switch`` (``PUT /live``) re-plans in the caller's thread and swaps the flight in; a planner
error propagates and the previous flight keeps flying. ``retarget`` (the designer, on every
edit) hands the flight a new plan that the thread applies between two steps, continuing the
flight without a jump (:mod:`trackdesigner.core.sim.retime`). With ``run=False`` no thread
starts; the state is the current flight's start.

Controls (any thread, e.g. viser callbacks; ``POST /live/pause|resume|reset``, ``PATCH /live``):
:meth:`LiveSession.pause` freezes simulated time (the thread waits on an Event until woken),
:meth:`~LiveSession.resume` continues from the same state, :meth:`~LiveSession.set_time_scale`
makes simulated time run ``scale`` x the wall clock, :meth:`~LiveSession.reset` flies the
current flight again from the start. The mapping wall -> simulated time is an anchor
``(wall0, sim0, scale)``: ``t_target = sim0 + (clock() - wall0) scale``; resume, a new flight
and a new scale re-anchor it, so simulated time never jumps and no catch-up burst follows.
The thread steps and publishes holding ``_step_lock``, which the controls take too: once
``pause()`` returns no further step is made, and ``reset()`` never races a step of the same
controller. Locks: ``_lock`` guards the shared fields (held briefly, never while stepping);
``_step_lock`` is the thread's while it steps; ``_switch_lock`` serialises switches, which
plan for tens of milliseconds without stopping the flight. A control waiting for the step
lock is counted, and the thread waits on a condition until it has had its turn (Python's
locks are not fair: the thread would take the step lock back at once when it runs behind).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from trackdesigner.app.flight import (
    FlightSpec,
    Plan,
    build_controller,
    new_simulation,
    plan_flight,
)
from trackdesigner.core.control.base import ControlOutput
from trackdesigner.core.control.lqr import LQRController
from trackdesigner.core.control.mpc import MPCController
from trackdesigner.core.sim.retime import retime, same_course
from trackdesigner.core.sim.simulation import Simulation
from trackdesigner.core.track.model import Track
from trackdesigner.core.vehicle import dynamics as dyn
from trackdesigner.io.builtin import default_track
from trackdesigner.io.formats import finite_json
from trackdesigner.server.api.errors import Conflict
from trackdesigner.server.api.store import Store

log = logging.getLogger(__name__)

RESTART_DELAY_S = 1.0
MAX_CATCHUP_S = 1.0  # further behind the wall clock (a stalled machine): skip ahead, no burst
DECIMALS = 5
JOIN_TIMEOUT_S = 5.0
SHUTDOWN_JOIN_S = 1.0
"""How long the process's shutdown waits for the live thread: it may be compiling the
simulator's kernels (a first run), which nothing interrupts; it is a daemon thread and ends
with the process (numba writes each cache file whole: a temporary file, then a rename)."""
MIN_TIME_SCALE = 0.05
MAX_TIME_SCALE = 20.0


@dataclass(frozen=True, eq=False)
class Snapshot:
    """One published state: ``data`` (read-only) and its JSON ``text`` (the stream message)."""

    seq: int
    data: Mapping[str, Any]
    text: str


@dataclass(eq=False)
class Flight:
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
        rows = finite_json(np.where(np.isfinite(out), out, np.nan).tolist())
    return tuple(tuple(r) for r in rows) if arr.ndim == 2 else tuple(rows)


def _num(x: float) -> float | None:
    return round(float(x), DECIMALS) if np.isfinite(x) else None


def rotor_thrust_n(sim: Simulation) -> float:
    """The total rotor thrust now, N: ``sum k_f w_i |w_i|`` over the rotor speeds in the state
    (the thrust model of :mod:`~trackdesigner.core.vehicle.dynamics`, so the actual thrust after the
    motor lag, not the commanded one)."""
    w = np.asarray(sim.x[dyn.ROTOR:dyn.ROTOR + 4], dtype=float)
    return float(sim.params[dyn.P_KF] * np.sum(w * np.abs(w)))


def flight_message(flight: Flight, out: ControlOutput | None, *, paused: bool = False,
                   time_scale: float = 1.0) -> dict[str, Any]:
    """The ``/live/stream`` message of the flight's current state.

    ``t`` and ``lap_times_s`` are the time flown (s; monotonic across re-targets),
    ``plan_t`` the current plan's time of the reference (it jumps when a re-target re-times
    the flight). ``reference_position`` is the reference the controller tracks now (its
    precomputed row, blends and re-timing included). Besides the state: ``paused``,
    ``time_scale`` (simulated / wall time), ``speed_mps`` (|velocity|), ``position_error_m``
    (|position - reference_position|) and ``thrust_n`` (:func:`rotor_thrust_n`).
    """
    sim, track = flight.sim, flight.plan.track
    x, ref = sim.x, sim.reference_position_m
    pos, vel = x[dyn.POS:dyn.POS + 3], x[dyn.VEL:dyn.VEL + 3]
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
        "crash_detail": r.crash_detail,
        "finished": r.finished,
        "done": sim.done or flight.failed,
        "track_id": flight.track_id,
        "track_name": track.name,
        "controller": flight.controller.name,
        "flight": flight.number,
        "paused": bool(paused),
        "time_scale": float(time_scale),
        "speed_mps": _num(float(np.linalg.norm(vel))),
        "position_error_m": _num(float(np.linalg.norm(pos - np.ravel(ref)))),
        "thrust_n": _num(rotor_thrust_n(sim)),
        "plan_t": _num(sim.plan_time_s),
    }


class LiveSession:
    """The live flight (one thread) and its latest snapshot."""

    def __init__(self, store: Store | None = None, *, track: Track | None = None,
                 spec: FlightSpec | None = None, rate_hz: float = 30.0, run: bool = True,
                 restart_delay_s: float = RESTART_DELAY_S,
                 max_catchup_s: float = MAX_CATCHUP_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """``store``: where ``switch`` finds track ids (None: only the home track);
        ``track`` (default: the built-in one) and ``spec``: the home flight, flown first and by
        ``switch(None, ...)``; ``clock``: the wall clock (s, monotonic) simulated time follows
        (tests pass a fake)."""
        if not (np.isfinite(rate_hz) and 1.0 <= rate_hz <= 1000.0):
            raise ValueError(f"live rate must be 1-1000 Hz, got {rate_hz}")
        self.store = store
        self.before_switch: Callable[[Track, FlightSpec], None] | None = None
        """Called by :meth:`switch` with the new track and spec before the flight changes
        (the designer re-plans and redraws; its error leaves everything as it was)."""
        self.rate_hz = float(rate_hz)
        self.run = run
        self.restart_delay_s = restart_delay_s
        self.max_catchup_s = max_catchup_s
        self.clock = clock
        self._lock = threading.Lock()  # the flight, snapshot, anchor and pending swap
        self._switch_lock = threading.Lock()  # one switch (PUT /live, reset) at a time
        self._step_lock = threading.RLock()  # held by the thread while it steps and publishes
        self._yield = threading.Condition(self._lock)  # the thread waits here for controls
        self._control_waiters = 0  # controls waiting for _step_lock (the thread yields to them)
        self._pending: tuple[Plan, bool] | None = None  # a retarget for the thread to apply
        self.retargets = 0
        self._paused = False
        self._time_scale = 1.0
        self._anchor_flight: Flight | None = None  # the flight the anchor is of (None: stale)
        self._anchor_wall = 0.0  # wall clock (s) at ...
        self._anchor_sim = 0.0  # ... this simulated time (s)
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._seq = 0
        self._subscribers = 0
        self._steps = 0
        self._dropped_s = 0.0
        self._home: Track = track if track is not None else default_track()
        self._flight = self._new_flight(None, self._home, spec or FlightSpec(), 1)
        self._snapshot = self._make_snapshot(self._flight, None)

    # -- lifecycle --

    def start(self) -> None:
        """Start the live thread (with ``run``; at most one)."""
        if not self.run or (self._thread is not None and self._thread.is_alive()):
            return
        with self._lock:
            self._anchor_flight = None  # simulated time follows the clock from now
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="trackdesigner-live",
                                        daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = JOIN_TIMEOUT_S) -> None:
        """End the thread promptly (it waits on an Event) and join it, for at most
        ``timeout_s`` (a shutdown passes ``SHUTDOWN_JOIN_S``: a compile is not waited for)."""
        self._stop.set()
        self._wake.set()
        with self._lock:
            self._yield.notify_all()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                # numba's first compile cannot be interrupted; the process ends it
                log.info("the live flight was still starting (compiling the simulator) after "
                         "%s s; not waiting for it", timeout_s)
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
        report = flight.plan.feasibility
        return {"track_id": flight.track_id, "track_name": flight.plan.track.name, **spec,
                "feasible": None if report is None else report.feasible,
                "running": self.running, "rate_hz": self.rate_hz, "flight": flight.number,
                "paused": self._paused, "time_scale": self._time_scale,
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

    # -- controls (any thread) --

    @property
    def paused(self) -> bool:
        return self._paused

    @property
    def time_scale(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self._time_scale

    def pause(self) -> None:
        """Freeze the flight: simulated time stops (from when this returns) until
        :meth:`resume`. Switches and resets while paused stay paused (at their start)."""
        with self._controlling():
            if self._paused:
                return
            with self._lock:
                self._paused = True
                self._republish_locked()
        self._wake.set()

    def resume(self) -> None:
        """Continue from the paused state, simulated time following the clock from now on
        (no jump, no catch-up)."""
        with self._controlling():
            if not self._paused:
                return
            with self._lock:
                self._paused = False
                self._anchor_locked(self._flight)
                self._republish_locked()
        self._wake.set()

    def set_time_scale(self, scale: float) -> None:
        """Simulated time advances ``scale`` x wall time, ``MIN_TIME_SCALE``-``MAX_TIME_SCALE``
        (ValueError otherwise), re-anchored now (no jump). ``max_catchup_s`` stays wall-clock
        seconds."""
        value = _time_scale(scale)
        with self._controlling(), self._lock:
            if value == self._time_scale:
                return
            if not self._paused and self._anchor_flight is self._flight:
                now = self.clock()
                self._anchor_sim += (now - self._anchor_wall) * self._time_scale
                self._anchor_wall = now
            self._time_scale = value
            self._republish_locked()
        self._wake.set()

    def reset(self) -> None:
        """Fly the current flight again from the start, now (flight number + 1; the same plan
        and controller), whether flying, paused (it stays paused, at the start), done or
        failed. Without the thread it is done here. Goes through :meth:`_restart`."""
        with self._switch_lock, self._controlling():
            with self._lock:
                old = self._flight
            self._restart(old)
            with self._lock:
                new = self._flight
                if new is not old and new.number <= old.number:  # an override kept the number
                    new.number = old.number + 1
                    self._publish_locked(new, None)
        self._wake.set()

    @contextlib.contextmanager
    def _controlling(self) -> Iterator[None]:
        """``_step_lock`` for a control: the thread, which would otherwise take it again at
        once when it runs behind (no fairness in Lock), lets waiting controls have it first."""
        with self._lock:
            self._control_waiters += 1
        try:
            self._step_lock.acquire()
        finally:
            with self._lock:
                self._control_waiters -= 1
        try:
            yield
        finally:
            self._step_lock.release()
            with self._lock:
                self._yield.notify_all()  # the thread may take the step lock again

    def _continue_anchor_locked(self, old: Flight, new: Flight) -> None:
        """``new`` takes over ``old``'s flight: the anchor (on the flight's clock
        ``sim.t``, which a re-timing continues, so the shift is 0) goes over with the clock's
        phase kept, so its next step is due when ``old``'s was (``_lock`` held; no-op unless
        the clock runs on ``old``). Re-anchoring at "now" instead would delay a step per
        take-over."""
        if self._anchor_flight is old:
            self._anchor_sim += new.sim.t - old.sim.t
            self._anchor_flight = new

    def _anchor_locked(self, flight: Flight) -> None:
        """Simulated time follows the clock from ``flight``'s t, now (``_lock`` held)."""
        self._anchor_flight = flight
        self._anchor_wall, self._anchor_sim = self.clock(), flight.sim.t

    def _republish_locked(self) -> None:
        """The current state again, with the current controls (``_lock`` held)."""
        flight = self._flight
        self._publish_locked(flight, flight.sim.last_output)

    # -- re-targeting (the designer: a new trajectory for the flight in the air) --

    def current(self) -> Flight:
        """The flight now (what is flown, its simulation, its number)."""
        with self._lock:
            return self._flight

    def retarget(self, plan: Plan, *, restart: bool = False) -> None:
        """Fly ``plan`` from here on (latest wins). With the thread running the switch is
        made by it between two steps; without (or paused), at once in the caller's thread.
        The flight continues (re-timed without a jump, :func:`~trackdesigner.core.sim.retime.
        retime`) unless ``restart``, the course (:func:`~trackdesigner.core.sim.retime.
        same_course`) or the controller's settings (:meth:`FlightSpec.flight_key`) changed,
        or the flight had ended or failed: then it starts over (flight number + 1)."""
        with self._lock:
            self._pending = (plan, restart)
        if not self.running or self.paused:  # nobody steps: switch now (a paused flight
            with self._switch_lock, self._controlling():  # shows the new reference at once)
                self._apply_pending()

    def _apply_pending(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, None
            flight = self._flight
        if pending is None:
            return
        plan, restart = pending
        sim, old = flight.sim, flight.plan
        new_controller = plan.spec.flight_key() != old.spec.flight_key()
        # a flight that ended (or failed) starts the new plan over: a new flight, a new number
        restart = (restart or new_controller or not same_course(old.track, plan.track)
                   or sim.done or flight.failed)
        controller = (build_controller(plan.vehicle, plan.spec) if new_controller
                      else flight.controller)
        new_sim = new_simulation(plan, log_flight=False, controller=controller)
        if not (restart or sim.k == 0):
            try:
                retime(sim, new_sim)
            except Exception:  # a bug must not stop the flight: start the new plan over
                log.exception("re-timing the live flight failed")
                new_sim = new_simulation(plan, log_flight=False, controller=controller)
                restart = True
        number = flight.number + 1 if restart else flight.number
        new = Flight(flight.track_id, plan, controller, new_sim, number)
        with self._lock:
            if not restart and self._flight is flight:
                self._continue_anchor_locked(flight, new)
            self._flight = new
            # Continuing: the MPC's last prediction stays on show until its next step.
            self._publish_locked(new, None if restart else sim.last_output)
            self.retargets += 1
        self._wake.set()

    # -- PUT /live --

    def switch(self, track_id: str | None, spec: FlightSpec) -> dict[str, Any]:
        """Fly ``track_id`` (None: the built-in track) with ``spec`` from the start.

        NotFound for an unknown id, TrackDesignerError when planning fails; either way the
        current flight goes on unchanged.
        """
        if track_id is None:
            track = self._home
        elif self.store is None:
            raise Conflict("no track store is attached to this live flight")
        else:
            track = self.store.get(track_id)
        if self.before_switch is not None:
            self.before_switch(track, spec)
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
                    number: int) -> Flight:
        plan = plan_flight(track, spec)
        controller = build_controller(plan.vehicle, spec)
        sim = new_simulation(plan, log_flight=False, controller=controller)
        return Flight(track_id, plan, controller, sim, number)

    def _make_snapshot(self, flight: Flight, out: ControlOutput | None,
                       data: dict[str, Any] | None = None) -> Snapshot:
        self._seq += 1
        data = self._message(flight, out) if data is None else data
        data["seq"] = self._seq
        return Snapshot(self._seq, MappingProxyType(data), json.dumps(data))

    def _message(self, flight: Flight, out: ControlOutput | None) -> dict[str, Any]:
        return flight_message(flight, out, paused=self._paused, time_scale=self._time_scale)

    def _publish_locked(self, flight: Flight, out: ControlOutput | None,
                        data: dict[str, Any] | None = None) -> None:
        self._snapshot = self._make_snapshot(flight, out, data)

    def _publish(self, flight: Flight, out: ControlOutput | None) -> None:
        """Publish ``flight``'s state unless a switch replaced it meanwhile; then apply a
        pending :meth:`retarget` (the live thread, between two steps)."""
        data = self._message(flight, out)  # built outside the lock
        with self._lock:
            if self._flight is flight:
                self._publish_locked(flight, out, data)
        if self._pending is not None:
            self._apply_pending()

    def _restart(self, flight: Flight) -> None:
        """The same flight again from the start (unless switched meanwhile); a pending
        :meth:`retarget` starts its plan over instead."""
        if self._pending is not None:
            with self._lock:
                self._flight.failed = True  # start the new plan over
            self._apply_pending()
            return
        sim = new_simulation(flight.plan, log_flight=False, controller=flight.controller)
        with self._lock:
            if self._flight is not flight:
                return
            new = Flight(flight.track_id, flight.plan, flight.controller, sim,
                          flight.number + 1)
            self._flight = new
            self._publish_locked(new, None)

    def _sleep(self, seconds: float | None) -> bool:
        """Wait up to ``seconds`` (None: until woken); True if woken (stop, switch, a control)."""
        woken = self._wake.wait(None if seconds is None else max(0.0, seconds))
        if woken:
            self._wake.clear()
        return woken

    def _loop(self) -> None:
        ended: Flight | None = None  # the flight over, waiting for its restart ...
        restart_due = 0.0  # ... at this wall clock time
        while not self._stop.is_set():
            with self._lock:  # a control is about to take the step lock: let it go first
                self._yield.wait_for(lambda: not self._control_waiters or self._stop.is_set(),
                                     timeout=JOIN_TIMEOUT_S)
            with self._step_lock:
                with self._lock:
                    flight = self._flight
                    if self._anchor_flight is not flight:  # a new flight (switch, restart)
                        self._anchor_locked(flight)
                    paused = self._paused
                delay: float | None
                if paused:
                    ended, delay = None, None  # wait for resume (or stop, switch, reset)
                elif flight.sim.done or flight.failed:
                    if ended is not flight:
                        ended, restart_due = flight, self.clock() + self.restart_delay_s
                    delay = restart_due - self.clock()
                    if delay <= 0.0:
                        ended = None
                        self._restart(flight)
                        continue
                else:
                    delay = self._fly(flight)
            self._sleep(delay)

    def _fly(self, flight: Flight) -> float:
        """Step ``flight`` up to the anchor's simulated time now (at most a publish period of
        steps), publish; the wall seconds until the next step is due. ``_step_lock`` held."""
        clock, sim = self.clock, flight.sim
        dt = sim.controller.dt_s
        with self._lock:
            scale = self._time_scale
            now = clock()
            behind = (self._anchor_sim + (now - self._anchor_wall) * scale - sim.t - dt) / scale
            if behind > self.max_catchup_s:  # the machine stalled (wall s): skip ahead, no burst
                self._anchor_wall += behind
                self._dropped_s += behind
            wall0, sim0 = self._anchor_wall, self._anchor_sim
        batch_end = now + 1.0 / self.rate_hz  # publish at least at the stream's rate
        out, steps = None, 0
        while not sim.done and sim0 + (clock() - wall0) * scale >= sim.t + dt:
            try:
                out = sim.step()
            except Exception:  # a numerical failure: restart this flight
                log.exception("the live flight failed at t = %.2f s", sim.t)
                flight.failed = True
                break
            steps += 1
            if self._stop.is_set() or self._flight is not flight or clock() >= batch_end:
                break
        if steps:
            with self._lock:
                self._steps += steps
            self._publish(flight, out)
        return wall0 + (sim.t + dt - sim0) / scale - clock()


def _time_scale(scale: Any) -> float:
    """``scale`` as a float in [MIN_TIME_SCALE, MAX_TIME_SCALE]; ValueError otherwise."""
    allowed = f"the time scale must be a finite number {MIN_TIME_SCALE}-{MAX_TIME_SCALE}"
    if isinstance(scale, bool):
        raise ValueError(f"{allowed}, got {scale!r}")
    try:
        value = float(scale)
    except (TypeError, ValueError):
        raise ValueError(f"{allowed}, got {scale!r}") from None
    if not (math.isfinite(value) and MIN_TIME_SCALE <= value <= MAX_TIME_SCALE):
        raise ValueError(f"{allowed}, got {scale!r}")
    return value
