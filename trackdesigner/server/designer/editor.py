"""The designer's planner thread: it re-solves on every gizmo move and panel edit.

Threading: viser runs gizmo callbacks on its thread pool; they only :meth:`Editor.post_move`
a command into a latest-wins slot (one pending pose per gate) and return. ONE planner thread
owns the :class:`MinSnapPlanner` (warm state, not thread-safe): it takes every pending pose
at once, so 50 quick moves cost a few solves, never a backlog, and the last solve is always on
the newest poses. It publishes an immutable :class:`DesignSnapshot`; a failed solve keeps the
last good trajectory and reports the reason (``on_error``).

The flight is the REST API's :class:`~trackdesigner.server.api.live.LiveSession` (one thread,
real time); the designer hands it each new plan with ``LiveSession.retarget``, which the live
thread applies between two steps without a jump (:mod:`trackdesigner.core.sim.retime`).

The race line (seconds to tens of seconds) is planned on its own thread
(``trackdesigner-designer-race``, :meth:`Editor.start_race`), with its own planner, while the
planner thread keeps answering drags and the drone keeps flying the current plan. It stops when
cancelled or when the track changes under it; otherwise it hands its plan to the planner
thread, which publishes it if the track is still the one it was planned for. The race line is
the design's plan until the next change, which is planned with the panel's timing again.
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

from trackdesigner.app.flight import (
    FlightSpec,
    Plan,
    checked,
    clearance_for,
    plan_flight,
)
from trackdesigner.core.errors import PlanningError, TrackDesignerError
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.planning.feasibility import FeasibilityReport
from trackdesigner.core.planning.minsnap import MinSnapPlanner
from trackdesigner.core.planning.pipeline import RACE_LIMIT_MARGIN
from trackdesigner.core.planning.repair import RepairResult, repaired_solve
from trackdesigner.core.planning.timing import segment_lengths
from trackdesigner.core.track.edits import move_gate
from trackdesigner.core.track.model import Track, with_effective_start
from trackdesigner.core.vehicle.params import get_vehicle

log = logging.getLogger(__name__)

PLANNER_THREAD = "trackdesigner-designer-planner"
RACE_THREAD = "trackdesigner-designer-race"
JOIN_TIMEOUT_S = 5.0
PREVIEW_REPAIR_ROUNDS = 3  # repair rounds of a drag's preview (the re-plan does the rest)
DRAG_SETTLE_S = 0.15  # the re-plan after a drag's preview waits this long for the next move
UNDO_DEPTH = 100  # tracks kept for undo (and as many for redo)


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
        self._planner = MinSnapPlanner(spec.planner)  # the planner thread's (re-made per vehicle)
        self._preview_repair: RepairResult | None = None  # the last preview's rows and pieces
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
        self._race_thread: threading.Thread | None = None
        self._race_cancel = threading.Event()
        self._race_result: tuple[Track, Plan, float] | None = None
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
            self._cond.notify_all()

    def post_edit(self, what: str, edit: TrackEdit) -> None:
        """Apply ``edit`` (Track -> Track; raises TrackDesignerError to refuse) to the newest
        track, after the pending moves; ``what`` names it in an error message. Edits are
        applied in the order posted (each is one user action, not a stream)."""
        with self._cond:
            self._edits.append((what, edit, True))
            self.posts += 1
            self._cond.notify_all()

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
            self._cond.notify_all()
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
            self._cond.notify_all()

    def reset(self, track: Track, spec: FlightSpec, timeout_s: float = 30.0) -> DesignSnapshot:
        """Design ``track`` with ``spec`` from now on (pending changes of the old track are
        dropped). Planned by the planner thread (which owns the planner); raises the planner's
        error, the current design staying as it was."""
        box: dict[str, Any]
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
            while (self._pending or self._edits or self._spec is not None or self._busy
                   or self._race_result is not None):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    # -- the race line (its own thread) --

    @property
    def racing(self) -> bool:
        """A race line is being planned."""
        thread = self._race_thread
        return thread is not None and thread.is_alive()

    def start_race(self, pieces: int, on_progress: Callable[[float, str], None],
                   on_done: Callable[[str | None, Plan | None], None]) -> bool:
        """Plan the race line of the current design (``pieces`` per segment, the race
        margin) in the background; False if one is already running. ``on_progress(fraction,
        message)`` reports from the race thread; ``on_done(error, plan)`` ends it: ``plan``
        is the race line handed to the planner thread (published unless the track changed
        meanwhile), or None with the reason (cancelled, the track changed, the planner's
        error)."""
        if self.racing:
            return False
        snap = self._snapshot
        spec = dataclasses.replace(snap.spec, timing_mode="race", optimize=False, alpha=None,
                                   lap_time_s=None, feasible=False,
                                   limit_margin=RACE_LIMIT_MARGIN, pieces=pieces)
        spec.timing()  # a bad pieces value is refused here, in the caller's thread
        self._race_cancel.clear()
        self._race_thread = threading.Thread(
            target=self._race, args=(snap.track, spec, on_progress, on_done), name=RACE_THREAD,
            daemon=True)
        self._race_thread.start()
        return True

    def cancel_race(self) -> None:
        """Stop the race line being planned (it reports "cancelled")."""
        self._race_cancel.set()

    def _race(self, track: Track, spec: FlightSpec, on_progress: Callable[[float, str], None],
              on_done: Callable[[str | None, Plan | None], None]) -> None:
        stale = "the track changed while the race line was planned"

        def progress(fraction: float, message: str) -> bool:
            if self._race_cancel.is_set() or self._snapshot.track != track or self._stop:
                return False
            on_progress(fraction, message)
            return True

        t0 = time.perf_counter()
        try:
            plan = plan_flight(track, spec, progress=progress)
        except TrackDesignerError as exc:
            on_done(str(exc), None)
            return
        except Exception as exc:  # a bug: say so, keep the designer alive
            log.exception("the race line failed")
            on_done(f"the race line failed: {type(exc).__name__}: {exc}", None)
            return
        if plan.race is not None and plan.race.cancelled:
            on_done("cancelled" if self._race_cancel.is_set() or self._stop else stale, None)
            return
        if self._snapshot.track != track:
            on_done(stale, None)
            return
        with self._cond:
            self._race_result = (track, plan, (time.perf_counter() - t0) * 1e3)
            self.posts += 1
            self._cond.notify_all()
        on_done(None, plan)

    def _take_race(self, track: Track, plan: Plan, ms: float) -> None:
        """Publish the race line if the design is still ``track`` (the planner thread). Its
        plan keeps the panel's spec: the next change is planned the panel's way again."""
        old = self._snapshot
        if old.track != track:
            return
        self._publish(DesignSnapshot(old.version + 1, track,
                                     dataclasses.replace(plan, spec=old.plan.spec), None, ms,
                                     old.layout))

    # -- lifecycle --

    def start(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop = False
        self._thread = threading.Thread(target=self._loop, name=PLANNER_THREAD, daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = JOIN_TIMEOUT_S) -> None:
        """Stop the planner and race threads, waiting for each at most ``timeout_s``."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        self._race_cancel.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        if self._race_thread is not None:
            self._race_thread.join(timeout_s)
            self._race_thread = None

    # -- the planner thread --

    def _solve(self, track: Track, spec: FlightSpec, check: bool = True) -> Plan:
        options = spec.planner_options(get_vehicle(spec.vehicle).limits)
        if options != self._planner.options:
            self._planner = MinSnapPlanner(options)
        return plan_flight(track, spec, planner=self._planner, check=check)

    def _loop(self) -> None:
        while True:
            with self._cond:
                while (not self._pending and not self._edits and self._spec is None
                       and not self._stop and self._reset is None
                       and self._race_result is None):
                    self._cond.wait()
                if self._stop:
                    return
                batch = None
                race, self._race_result = self._race_result, None
                if self._reset is None:
                    batch = (self._pending, self._edits, self._spec)
                    self._pending, self._edits, self._spec = {}, [], None
                self._busy = True
            try:
                if race is not None:
                    self._take_race(*race)
                if batch is None:
                    self._take_reset()
                elif batch[0] or batch[1] or batch[2] is not None:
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
        if error is None and moves and not edits and spec is None \
                and new_spec.timing_mode == "limits" and self._preview(old, track, t0):
            if self._wait_for_work(DRAG_SETTLE_S):
                return  # a newer move waits: its own preview comes next, the re-timing later
            old, t0 = self._snapshot, time.perf_counter()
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

    def _preview(self, old: DesignSnapshot, track: Track, t0: float) -> bool:
        """A gizmo move under the "within limits" timing: the moved track on the previous
        durations first (one fixed-time solve, a fraction of a millisecond), so the spline
        follows the drag at once; the re-timing to the limits (tens of ms) comes after it,
        unless a newer move is already waiting. False if that solve fails (the caller plans
        the usual way)."""
        try:
            segment_lengths(track)  # coincident gates are refused here, as the planner does
            course = with_effective_start(track)
            planner = self._planner.for_track(course)
            # Repaired like the plan (a few rounds, from the old plan's pieces): the spline
            # that follows the drag keeps off the frames and obstacles it is dragged past.
            # The previous preview's rows carry over (a drag moves one gate a little: most
            # contacts stay), so a drag past a frame is usually one solve and one check.
            T = old.plan.trajectory.segment_durations_s
            kept = self._preview_repair
            if kept is not None and len(kept.pieces) != T.size:
                kept = None
            res = repaired_solve(planner.solve, planner.well_posed().solve, course, T,
                                 clearance_for(old.plan.vehicle),
                                 rows=kept.rows if kept is not None else None,
                                 pieces=(kept.pieces if kept is not None
                                         else old.plan.trajectory.pieces),
                                 max_rounds=PREVIEW_REPAIR_ROUNDS)
            self._preview_repair = res
            sol = res.solution
        except TrackDesignerError:
            return False
        preview = Plan(track, old.plan.vehicle, sol.trajectory, old.plan.spec)
        ms = (time.perf_counter() - t0) * 1e3
        self._publish(DesignSnapshot(old.version + 1, track, preview, None, ms, old.layout))
        return True

    def _wait_for_work(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for more work (a drag's next move); True if it came. The
        re-timing after a preview (a full plan, up to a few hundred ms with the repair) waits
        for the drag to pause, so it does not hold up the next move's preview."""
        with self._cond:
            return self._cond.wait_for(self._work_locked, timeout_s)

    def _work_locked(self) -> bool:
        """Whether anything waits for the planner thread (call with the lock held)."""
        return bool(self._pending or self._edits or self._spec is not None
                    or self._reset is not None or self._stop or self._race_result is not None)

    def _has_work(self) -> bool:
        with self._cond:
            return self._work_locked()

    def _publish(self, snap: DesignSnapshot) -> None:
        self._snapshot = snap
        if self.on_plan is not None:
            self.on_plan(snap)

