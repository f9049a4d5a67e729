"""The designer's threads: the planner (re-solves on every gizmo move) and the live flight.

Threading: viser runs gizmo callbacks on its thread pool; they only :meth:`Editor.post_move`
a command into a latest-wins slot (one pending pose per gate) and return. ONE planner thread
owns the :class:`MinSnapPlanner` (warm state, not thread-safe): it takes every pending pose
at once, so 50 quick moves cost a few solves, never a backlog, and the last solve is always on
the newest poses. It publishes an immutable :class:`DesignSnapshot`; a failed solve keeps the
last good trajectory and reports the reason (``on_error``).

The flight is a :class:`DesignerFlight`, the REST API's :class:`LiveSession` (one thread,
real time) that can be re-targeted mid-flight by :func:`retime_simulation` (see there how the
reference stays continuous). The switch runs in the live thread between two steps.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from trackdesigner.core.control.lqr import ControlOutput
from trackdesigner.core.errors import PlanningError, TrackDesignerError
from trackdesigner.core.geometry.frames import FloatArray
from trackdesigner.core.planning.feasibility import FeasibilityReport
from trackdesigner.core.planning.minsnap import MinSnapPlanner
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.sim.simulation import Simulation
from trackdesigner.core.track.edits import move_gate
from trackdesigner.core.track.model import Track
from trackdesigner.server.api.errors import Conflict
from trackdesigner.server.api.jobs import (
    FlightSpec,
    Plan,
    build_controller,
    checked,
    new_simulation,
    plan_flight,
)
from trackdesigner.server.api.live import LiveSession, _Flight

log = logging.getLogger(__name__)

PLANNER_THREAD = "trackdesigner-designer-planner"
BLEND_S = 0.5  # the reference blends from the old to the new trajectory over this time
SEARCH_SAMPLES = 400
JOIN_TIMEOUT_S = 5.0
UNDO_DEPTH = 100  # tracks kept for undo (and as many for redo)


# --- re-targeting a flight without a jump -----------------------------------------------------

def closest_time(traj: Trajectory, point: FloatArray, t_lo: float, t_hi: float,
                 samples: int = SEARCH_SAMPLES) -> float:
    """The time in [t_lo, t_hi] (s) of ``traj``'s point closest to ``point`` (world m):
    a dense search, refined by Newton steps on d/dt |p(t) - point|^2 = 0."""
    t = np.linspace(t_lo, t_hi, samples)
    d = np.linalg.norm(traj.evaluate(t) - point, axis=1)
    best = float(t[int(np.argmin(d))])
    for _ in range(4):
        p, v, a = traj.evaluate_up_to(best, 2)
        e = np.ravel(p) - point
        v, a = np.ravel(v), np.ravel(a)
        curv = float(v @ v + e @ a)
        if curv <= 1e-12:
            break
        best = float(np.clip(best - float(e @ v) / curv, t_lo, t_hi))
    return best


def retime_simulation(old: Simulation, plan: Plan, controller: Any,
                      blend_s: float = BLEND_S) -> Simulation:
    """A simulation of ``plan`` that continues ``old``'s flight (state, progress) WITHOUT a
    jump of the reference.

    Choice: keep flying, do not re-plan from the current state. The new trajectory starts at
    the time ``t_new`` of its point closest to the current reference point, searched within
    the current segment and its neighbours (the gates passed stay passed, no rewinding to a
    lap's crossing point). A re-plan from the drone's state would change the designed
    trajectory itself (what the user edits); the re-timing leaves it as designed. Where the
    edited gate is close ahead the closest point can still be far, so the reference (position,
    velocity, acceleration, yaw) is blended smoothly from the old one to the new one over
    ``blend_s``: at the switch it equals the reference the old flight would have used next
    (continuous, also across a chain of quick switches), after ``blend_s`` it is the new
    trajectory. Time on the new simulation's grid is ``k dt``; the new reference is sampled at
    ``t_new + (j - k) dt``, so no rounding of ``t_new`` to the grid.

    The race state (gates passed, passage times) is carried over; ``old`` is not modified.
    """
    dt = controller.dt_s
    new = new_simulation(plan, log_flight=False, controller=controller)
    old_traj, new_traj = old.traj, plan.trajectory
    k_old = old.k
    q = old.reference_rows(k_old, 1)[0][0]
    t_old = old.t
    if t_old >= old_traj.duration_s:
        t_new = new_traj.duration_s + (t_old - old_traj.duration_s)
    else:
        starts = new_traj.segment_start_times_s
        ends = np.append(starts[1:], new_traj.duration_s)
        s = int(np.searchsorted(old_traj.segment_start_times_s, t_old, side="right") - 1)
        s = min(max(s, 0), new_traj.n_segments - 1)
        lo, hi = starts[max(s - 1, 0)], ends[min(s + 1, new_traj.n_segments - 1)]
        t_new = closest_time(new_traj, q, float(lo), float(hi))
    k_new = min(int(np.floor(t_new / dt + 1e-9)), new.n_outer_max - 1)
    k_new = max(k_new, 0)
    offset = t_new - k_new * dt
    times = new.outer_times_s + offset
    p, v, a, psi, rate = (x.copy() for x in new.sampler.sample(times))
    nb = max(1, round(blend_s / dt))
    count = min(nb, p.shape[0] - k_new)
    op, ov, oa, opsi, orate = old.reference_rows(k_old, count)
    turn = 2.0 * np.pi * np.round((opsi[0] - psi[k_new]) / (2.0 * np.pi))
    psi += turn  # the same heading, not one turn apart (unwrapped yaws of two trajectories)
    u = np.arange(count) / nb
    w = (u * u * (3.0 - 2.0 * u))[:, None]  # smoothstep: 0 at the switch
    sl = slice(k_new, k_new + count)
    for new_arr, old_arr in ((p, op), (v, ov), (a, oa)):
        new_arr[sl] = (1.0 - w) * old_arr + w * new_arr[sl]
    psi[sl] = (1.0 - w[:, 0]) * opsi + w[:, 0] * psi[sl]
    rate[sl] = (1.0 - w[:, 0]) * orate + w[:, 0] * rate[sl]
    new.set_reference(p, v, a, psi, rate)
    new.continue_from(old, k_new)
    return new


def needs_restart(old: Track, new: Track) -> bool:
    """True if a flight of ``old`` cannot continue on ``new`` (another course: gate count,
    order (by name), laps, open/closed), only start over."""
    return (len(old.gates) != len(new.gates) or old.laps != new.laps
            or old.closed != new.closed
            or [g.name for g in old.gates] != [g.name for g in new.gates])


class DesignerFlight(LiveSession):
    """The live flight of the designed track: a :class:`LiveSession` (its thread, snapshots,
    restarts) whose flight :meth:`retarget` moves onto a new trajectory mid-flight."""

    def __init__(self, track: Track, spec: FlightSpec | None = None, **kwargs: Any) -> None:
        self._design_track = self._initial_track = track
        self._design_spec = spec or FlightSpec()
        self.on_switch: Callable[[Track, FlightSpec], None] | None = None
        self.on_store: Callable[[], None] | None = None  # the store was attached
        self._pending: tuple[Plan, bool] | None = None
        self.retargets = 0
        super().__init__(None, **kwargs)

    @property
    def store(self) -> Any:
        """The REST API's track store (attached by ``create_app``; None before)."""
        return self._store

    @store.setter
    def store(self, value: Any) -> None:
        self._store = value
        hook = getattr(self, "on_store", None)
        if hook is not None and value is not None:
            hook()

    def _new_flight(self, track_id: str | None, track: Track, spec: FlightSpec,
                    number: int) -> _Flight:
        if track_id is None:  # LiveSession's "built-in track" is the designed one here
            track, spec = self._design_track, self._design_spec
        return super()._new_flight(track_id, track, spec, number)

    def switch(self, track_id: str | None, spec: FlightSpec) -> dict[str, Any]:
        """``PUT /live``: the designer (``on_switch``) plans the new track and redraws its
        scene first (its error keeps everything as it was), then the flight restarts on it.
        ``track_id`` None is the track the designer started with."""
        if self.on_switch is None:
            raise Conflict("no designer follows this flight: it cannot be switched")
        if track_id is not None and self.store is None:
            raise Conflict("no track store is attached to the designer's flight")
        track = self._initial_track if track_id is None else self.store.get(track_id)
        self.on_switch(track, spec)
        self._design_track, self._design_spec = track, spec
        return super().switch(track_id, spec)

    def current(self) -> _Flight:
        return self._flight

    def retarget(self, plan: Plan, *, restart: bool = False) -> None:
        """Fly ``plan`` from here on (latest wins). With the thread running the switch is
        made by it between two steps; without (or paused), at once in the caller's thread.
        The flight continues (re-timed, no jump) unless ``restart``, the course or the controller's
        settings changed (:meth:`FlightSpec.flight_key`): then it starts over (flight
        number + 1)."""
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
        self._design_track, self._design_spec = plan.track, plan.spec
        sim, old = flight.sim, flight.plan
        new_controller = plan.spec.flight_key() != old.spec.flight_key()
        restart = restart or new_controller or needs_restart(old.track, plan.track)
        controller = (build_controller(plan.vehicle, plan.spec) if new_controller
                      else flight.controller)
        if restart or sim.done or flight.failed or sim.k == 0:
            new_sim = new_simulation(plan, log_flight=False, controller=controller)
        else:
            try:
                new_sim = retime_simulation(sim, plan, controller)
            except Exception:  # a bug must not stop the flight: start the new plan over
                log.exception("re-timing the live flight failed")
                new_sim = new_simulation(plan, log_flight=False, controller=controller)
                restart = True
        number = flight.number + 1 if restart else flight.number
        new = _Flight(flight.track_id, plan, controller, new_sim, number)
        with self._lock:
            if not restart and self._flight is flight:
                self._continue_anchor_locked(flight, new)
            self._flight = new
            # Continuing: the MPC's last prediction stays on show until its next step.
            self._publish_locked(new, None if restart else getattr(sim, "last_output", None))
            self.retargets += 1
        self._wake.set()

    def _publish(self, flight: _Flight, out: ControlOutput | None) -> None:
        super()._publish(flight, out)
        if self._pending is not None:  # the live thread, between two steps
            self._apply_pending()

    def _restart(self, flight: _Flight) -> None:
        if self._pending is not None:
            with self._lock:
                self._flight.failed = True  # start the new plan over
            self._apply_pending()
            return
        super()._restart(flight)


# --- the planner thread ----------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class DesignSnapshot:
    """The latest design: the edited ``track`` with ``spec`` and, of the last good solve,
    ``plan`` (its track, spec, trajectory, feasibility). ``error`` is why the newest change
    failed (None: ``plan`` is of ``track``). ``version`` counts published snapshots;
    ``layout`` counts changes other than gizmo moves (gates added, removed, reordered,
    resized, renamed, edited numerically, a new track): the scene redraws its gates when it
    changes."""

    version: int
    track: Track
    plan: Plan
    error: str | None
    solve_ms: float
    layout: int = 0

    @property
    def spec(self) -> FlightSpec:
        return self.plan.spec

    @property
    def feasibility(self) -> FeasibilityReport | None:
        return self.plan.feasibility


TrackEdit = Callable[[Track], Track]


class Editor:
    """The planner thread and its inbox: gizmo moves (latest wins per gate), panel edits of
    the track (in order) and a new spec (latest wins); one solve takes all that is pending."""

    def __init__(self, track: Track, spec: FlightSpec | None = None, *,
                 on_plan: Callable[[DesignSnapshot], None] | None = None,
                 on_error: Callable[[DesignSnapshot], None] | None = None) -> None:
        spec = spec or FlightSpec()
        self.on_plan, self.on_error = on_plan, on_error
        self._planner = MinSnapPlanner(spec.planner)  # the planner thread's, after start
        self._cond = threading.Condition()
        self._pending: dict[int, tuple[FloatArray, FloatArray]] = {}
        self._edits: list[tuple[str, TrackEdit, bool]] = []  # (what, edit, undoable)
        self._history: deque[Track] = deque(maxlen=UNDO_DEPTH)  # tracks before each change
        self._future: deque[Track] = deque(maxlen=UNDO_DEPTH)  # undone tracks, for redo
        self._spec: FlightSpec | None = None
        self._busy = False
        self._stop = False
        self._reset: tuple[Track, FlightSpec, threading.Event, dict[str, Any]] | None = None
        self._thread: threading.Thread | None = None
        self.posts = 0
        self.solves = 0
        t0 = time.perf_counter()
        plan = self._solve(track, spec)  # the initial track must plan (raises otherwise)
        self._snapshot = DesignSnapshot(1, track, plan, None, (time.perf_counter() - t0) * 1e3)

    def latest(self) -> DesignSnapshot:
        return self._snapshot

    @property
    def spec(self) -> FlightSpec:
        """The spec of the last good solve."""
        return self._snapshot.plan.spec

    # -- from viser's callbacks (any thread) --

    def post_move(self, i: int, position: FloatArray, wxyz: FloatArray) -> None:
        """Gate ``i`` is now at ``position``/``wxyz``; overwrites an unsolved pose of gate i."""
        if not 0 <= i < len(self._snapshot.track.gates):
            raise IndexError(f"no gate {i}")
        with self._cond:
            self._pending[i] = (np.array(position, dtype=float), np.array(wxyz, dtype=float))
            self.posts += 1
            self._cond.notify()

    def post_edit(self, what: str, edit: TrackEdit) -> None:
        """Apply ``edit`` (Track -> Track; raises TrackDesignerError to refuse) to the newest
        track, after the pending moves; ``what`` names it in an error message. Edits are
        applied in the order posted (each is one user action, not a stream)."""
        with self._cond:
            self._edits.append((what, edit, True))
            self.posts += 1
            self._cond.notify()

    # -- undo / redo: the track's history (the spec is a setting, not history) --

    def mark_undo_point(self) -> None:
        """A change starts (a drag): the design as it is now is what :meth:`undo` restores."""
        with self._cond:
            self._remember_locked(self._snapshot.track)

    def _remember_locked(self, track: Track) -> None:
        if not self._history or self._history[-1] != track:
            self._history.append(track)
        self._future.clear()

    def undo(self) -> bool:
        """Back to the track before the last change (False: nothing to undo)."""
        return self._travel(self._history, self._future, "undo")

    def redo(self) -> bool:
        """Forward to the track the last undo left (False: nothing to redo)."""
        return self._travel(self._future, self._history, "redo")

    def _travel(self, source: deque[Track], sink: deque[Track], what: str) -> bool:
        with self._cond:
            if not source:
                return False
            target = source.pop()
            sink.append(self._snapshot.track)
            self._edits.append((what, lambda _track: target, False))
            self.posts += 1
            self._cond.notify()
        return True

    @property
    def can_undo(self) -> bool:
        return bool(self._history)

    @property
    def can_redo(self) -> bool:
        return bool(self._future)

    def post_spec(self, spec: FlightSpec) -> None:
        """Plan (and fly) with ``spec`` from now on; overwrites an unsolved spec."""
        with self._cond:
            self._spec = spec
            self.posts += 1
            self._cond.notify()

    def reset(self, track: Track, spec: FlightSpec, timeout_s: float = 30.0) -> DesignSnapshot:
        """Design ``track`` with ``spec`` from now on (pending changes of the old track are
        dropped). Planned by the planner thread (which owns the planner); raises the planner's
        error, the current design staying as it was."""
        done, box = threading.Event(), {}
        with self._cond:
            self._pending, self._edits, self._spec = {}, [], None
            self._remember_locked(self._snapshot.track)  # undo goes back to the old track
            self._reset = (track, spec, done, box)
            self._cond.notify_all()
        if self._thread is None or not self._thread.is_alive():
            self._take_reset()  # no thread (tests, a stopped designer): plan here
        if not done.wait(timeout_s):
            raise PlanningError("the designer's planner did not answer in time")
        if "error" in box:
            raise box["error"]
        return box["snapshot"]

    def _take_reset(self) -> None:
        with self._cond:
            command, self._reset = self._reset, None
        if command is None:
            return
        track, spec, done, box = command
        t0 = time.perf_counter()
        try:
            plan = self._solve(track, spec)
            old = self._snapshot
            snap = DesignSnapshot(old.version + 1, track, plan, None,
                                  (time.perf_counter() - t0) * 1e3, old.layout + 1)
            self._snapshot = snap
            box["snapshot"] = snap
        except TrackDesignerError as exc:
            box["error"] = exc
        finally:
            done.set()

    def wait_idle(self, timeout_s: float = 10.0) -> bool:
        """True once nothing is pending or being solved (for tests and scripts)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._pending or self._edits or self._spec is not None or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    # -- lifecycle --

    def start(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop = False
        self._thread = threading.Thread(target=self._loop, name=PLANNER_THREAD, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(JOIN_TIMEOUT_S)
            self._thread = None

    # -- the planner thread --

    def _solve(self, track: Track, spec: FlightSpec, check: bool = True) -> Plan:
        if spec.planner != self._planner.options:
            self._planner = MinSnapPlanner(spec.planner)
        return plan_flight(track, spec, planner=self._planner, check=check)

    def _loop(self) -> None:
        while True:
            with self._cond:
                while (not self._pending and not self._edits and self._spec is None
                       and not self._stop and self._reset is None):
                    self._cond.wait()
                if self._stop:
                    return
                batch = None
                if self._reset is None:
                    batch = (self._pending, self._edits, self._spec)
                    self._pending, self._edits, self._spec = {}, [], None
                self._busy = True
            try:
                if batch is None:
                    self._take_reset()
                else:
                    self._apply(*batch)
            except Exception:  # a bug: keep the thread (and the last good spline) alive
                log.exception("the designer's planner failed")
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()

    def _apply(self, moves: dict[int, tuple[FloatArray, FloatArray]],
               edits: list[tuple[str, TrackEdit, bool]], spec: FlightSpec | None) -> None:
        """Moves, then edits, then the spec; one solve. A failed solve keeps the last good
        plan; the moves stay in the track (the next drag goes on from there), refused or
        failing edits and spec are dropped."""
        old = self._snapshot
        t0 = time.perf_counter()
        track = old.track
        layout = old.layout
        error: str | None = None
        for i, (pos, wxyz) in sorted(moves.items()):
            try:
                track = move_gate(track, i, pos, wxyz)
            except TrackDesignerError as exc:  # a gate deleted meanwhile, a non-finite pose
                error = f"gate {i}: {exc}"
        moved = track
        undoable = False
        for what, edit, record in edits:
            try:
                track = edit(track)
                layout += 1
                undoable |= record
            except TrackDesignerError as exc:
                error = f"{what}: {exc}"
                break
        new_spec = spec if spec is not None else old.plan.spec
        if error is None:
            try:
                plan = self._solve(track, new_spec, check=False)
            except TrackDesignerError as exc:
                error = str(exc)
        self.solves += 1
        ms = (time.perf_counter() - t0) * 1e3
        if error is not None:
            if edits or spec is not None:  # the panel's change is refused: undo it
                track, layout = moved, old.layout
            snap = DesignSnapshot(old.version + 1, track, old.plan, error, ms, layout)
            self._snapshot = snap
            if self.on_error is not None:
                self.on_error(snap)
            return
        if undoable:
            with self._cond:
                self._remember_locked(moved)
        self._publish(DesignSnapshot(old.version + 1, track, plan, None, ms, layout))
        if plan.feasibility is None and not self._has_work():
            # The geometry went out first; the limits check (a few ms on 15 gates) follows,
            # unless a newer change is already waiting (its own solve will be checked).
            snap = self._snapshot
            self._publish(dataclasses.replace(snap, version=snap.version + 1,
                                              plan=checked(plan)))

    def _has_work(self) -> bool:
        with self._cond:
            return bool(self._pending or self._edits or self._spec is not None
                        or self._reset is not None or self._stop)

    def _publish(self, snap: DesignSnapshot) -> None:
        self._snapshot = snap
        if self.on_plan is not None:
            self.on_plan(snap)

