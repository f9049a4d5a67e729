"""The designer's control panel (viser GUI, shared by every browser).

Sections: *Live* (status, lap timer, gates passed, crash notices, uPlot plots of position
error, speed and thrust), *Flight* (play / pause / reset, speed-up, controller, MPC horizon
and rate, drag compensation, wind, vehicle), *Timing & planner* (constant speed or optimised
with its knob, degree, minimised derivative, within the opening, stretch to the limits),
*Race line* (pieces, plan in the background with a progress bar, cancel),
*Track* (name, closed loop, laps, start pose, undo / redo) and *Files* (:mod:`.files`). Each
browser's own *View* and *Selected gate* are in :mod:`.browser`. The folders a user needs
less often start folded, so the panel fits a laptop's screen.

Threading: viser calls the controls' callbacks on its thread pool; they only post commands
(:meth:`Editor.post_spec`, :meth:`Editor.post_edit`, the flight's pause / speed-up / reset)
and return. :meth:`Panel.sync` sets the controls from a :class:`DesignSnapshot` (the planner
thread calls it after every solve: a refused change shows the last good values again); a
value assigned from Python fires the callbacks synchronously in the assigning thread, so a
thread-local flag tells those apart from the user's changes. Plots and the status are ring
buffers fed by :meth:`Panel.update_live` (the render thread).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import viser
import viser.uplot as uplot

from trackdesigner.app import summary
from trackdesigner.app.flight import FlightSpec
from trackdesigner.core.control.mpc import MAX_HORIZON_STEPS, RATE_RANGE_HZ, MPCConfig
from trackdesigner.core.errors import TrackDesignerError
from trackdesigner.core.geometry.polynomial import hermite_order
from trackdesigner.core.geometry.types import vec3
from trackdesigner.core.planning.minsnap import ACCELERATION, PlannerOptions
from trackdesigner.core.planning.race import RACE_PIECES
from trackdesigner.core.planning.trajectory import DERIVATIVE_NAMES
from trackdesigner.core.sim.disturbances import WindConfig
from trackdesigner.core.track import edits
from trackdesigner.core.track.model import MAX_LAPS, Track
from trackdesigner.core.vehicle.params import PRESETS
from trackdesigner.server.designer.editor import DesignSnapshot, Editor

Notify = Callable[[viser.ClientHandle | None, str, str, bool], None]

TIME_SCALES = ("0.25x", "0.5x", "1x", "2x", "4x", "8x")
CONTROLLERS = {"MPC": "mpc", "LQR": "lqr"}
TIMING_MODES = ("Constant speed", "Optimised: mean speed", "Optimised: lap time",
                "Optimised: time weight", "Within limits")
LIMITS_MODE = TIMING_MODES[4]
DEGREES = ("3", "5", "7", "9")
MINIMIZE = {v: k for k, v in DERIVATIVE_NAMES.items() if v >= 1}  # order -> name
PLOT_WINDOW_S = 20.0
PLOT_POINTS = 400  # ring buffer length per series (20 s at 20 Hz)


def timing_label(spec: FlightSpec) -> str:
    """The Timing dropdown's entry for ``spec``'s timing."""
    if spec.timing_mode == "limits":
        return LIMITS_MODE
    if not spec.optimize:
        return TIMING_MODES[0]
    if spec.lap_time_s is not None:
        return TIMING_MODES[2]
    return TIMING_MODES[3] if spec.alpha is not None else TIMING_MODES[1]


def gate_label(i: int, name: str | None) -> str:
    """The gate dropdown's entry of gate ``i`` (0-based): its place in the course, 1-based,
    and its name."""
    return f"{i + 1}. {name}" if name else f"{i + 1}. (unnamed)"


class Synced:
    """Controls that Python also sets: a value assigned from Python fires the callbacks
    synchronously in the assigning thread, so a thread-local flag tells our own sync apart
    from the user's change."""

    def __init__(self) -> None:
        self._local = threading.local()

    @property
    def _syncing(self) -> bool:
        return getattr(self._local, "syncing", False)

    def _set(self, handle: Any, attr: str, value: Any) -> None:
        """Assign ``handle.attr = value`` without posting it back (our own sync)."""
        self._local.syncing = True
        try:
            setattr(handle, attr, value)
        finally:
            self._local.syncing = False


def continuity_for(degree: int) -> int:
    """The paper's acceleration continuity where the degree allows it, else the highest."""
    return min(ACCELERATION, hermite_order(degree))


class Panel(Synced):
    """The shared panel's controls and their callbacks."""

    def __init__(self, server: viser.ViserServer, editor: Editor, *, flight: Any | None,
                 notify: Notify,
                 on_colour_by_speed: Callable[[bool], None] | None = None,
                 on_show_flown: Callable[[bool], None] | None = None) -> None:
        super().__init__()
        self.server, self.editor, self.flight = server, editor, flight
        self.notify = notify
        self.on_colour_by_speed = on_colour_by_speed
        self.on_show_flown = on_show_flown
        self._seen_scale: float | None = None  # the flight's time scale last shown
        self._plot: deque[tuple[float, float, float, float]] = deque(maxlen=PLOT_POINTS)
        self._plot_flight = -1
        self._crash_flight = -1
        self._finish_flight = -1
        snap = editor.latest()
        gui = server.gui
        self._build_live(gui)
        self._build_flight(gui, snap.spec)
        self._build_planner(gui, snap.spec)
        self._build_race(gui)
        self._build_track(gui, snap.track)
        self.sync(snap)

    # -- building --

    def _build_live(self, gui: viser.GuiApi) -> None:
        with gui.add_folder("Live", order=0):
            self.status = gui.add_markdown("starting ...")
            self.show_flown = gui.add_checkbox(
                "Show flown path", False,
                hint="The last lap as flown, coloured by the position error (dark: on the "
                     "reference, bright: off it), beside the planned spline")
            self.plot_error = self._plot_handle(gui, "Position error (m)", "#d03030")
            self.plot_speed = self._plot_handle(gui, "Speed (m/s)", "#2060d0")
            self.plot_thrust = self._plot_handle(gui, "Thrust (N)", "#208040")
        self.show_flown.on_update(self._on_show_flown)

    @staticmethod
    def _plot_handle(gui: viser.GuiApi, title: str, colour: str) -> Any:
        """A uPlot line of one series against the flight time in seconds (not a date)."""
        empty = np.zeros(0)
        return gui.add_uplot(
            (empty, empty),
            (uplot.Series(label="t (s)"),
             uplot.Series(label=title, stroke=colour, width=2)),
            title=title, aspect=3.0, scales={"x": uplot.Scale(time=False)},
            legend=uplot.Legend(show=False))

    def _build_flight(self, gui: viser.GuiApi, spec: FlightSpec) -> None:
        with gui.add_folder("Flight", order=1, expand_by_default=False):
            self.play = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE,
                                       hint="Pause or resume the simulated flight")
            self.reset = gui.add_button("Reset flight", icon=viser.Icon.REFRESH,
                                        hint="Start the flight over from the start pose")
            self.time_scale = gui.add_dropdown("Speed-up", TIME_SCALES, initial_value="1x",
                                               hint="Simulated seconds per wall-clock second")
            self.controller = gui.add_dropdown("Controller", tuple(CONTROLLERS),
                                               initial_value="MPC")
            self.mpc_horizon = gui.add_number("MPC horizon (steps)", spec.mpc_horizon,
                                              min=1, max=MAX_HORIZON_STEPS, step=1)
            self.mpc_rate = gui.add_number("MPC rate (Hz)", spec.mpc_rate_hz,
                                           min=RATE_RANGE_HZ[0], max=RATE_RANGE_HZ[1], step=1.0)
            self.drag = gui.add_checkbox("Drag compensation", spec.drag_compensation)
            self.observer = gui.add_checkbox(
                "Disturbance observer", spec.disturbance_observer,
                hint="Estimate the wind and model errors and take them off the command "
                     "(off: the paper's controllers)")
            self.ilc = gui.add_checkbox(
                "Learn across laps (ILC)", spec.ilc,
                hint="Correct each lap's reference by the last lap's tracking error (a closed "
                     "track flown for several laps)")
            self.wind = gui.add_vector3("Wind mean (m/s)", spec.wind.mean_mps, step=0.5)
            self.gusts = gui.add_number("Gust std (m/s)", spec.wind.gust_std_mps, min=0.0,
                                        max=10.0, step=0.1)
            self.vehicle = gui.add_dropdown("Vehicle", tuple(sorted(PRESETS)),
                                            initial_value=spec.vehicle)
        self.play.on_click(self._on_play)
        self.reset.on_click(self._on_reset)
        self.time_scale.on_update(self._on_time_scale)
        for h in (self.controller, self.mpc_horizon, self.mpc_rate, self.drag, self.observer,
                  self.ilc, self.wind, self.gusts, self.vehicle):
            h.on_update(self._on_spec)

    def _build_planner(self, gui: viser.GuiApi, spec: FlightSpec) -> None:
        with gui.add_folder("Timing & planner", order=2, expand_by_default=False):
            self.timing = gui.add_dropdown("Timing", TIMING_MODES,
                                           initial_value=timing_label(spec))
            self.limit_margin = gui.add_number(
                "Limit margin", spec.limit_margin, min=0.05, max=1.0, step=0.05,
                visible=spec.timing_mode == "limits",
                hint="Fraction of the vehicle's limits the timing within limits plans to")
            self.speed = gui.add_number("Speed (m/s)", spec.speed_mps, min=0.5, max=40.0,
                                        step=0.5, hint="Constant speed, or the mean speed "
                                                       "the optimised timing aims for")
            self.lap_time = gui.add_number("Lap time (s)", 30.0, min=0.5, max=290.0, step=0.5,
                                           visible=False)
            self.alpha = gui.add_number("Time weight (alpha)", 100.0, min=1e-3, max=1e7,
                                        step=1.0, visible=False,
                                        hint="Cost per second of flight time")
            self.feasible = gui.add_checkbox("Stretch to the limits", spec.feasible,
                                             hint="Slow the timing down until the vehicle's "
                                                  "limits hold")
            self.degree = gui.add_dropdown("Degree", DEGREES,
                                           initial_value=str(spec.planner.degree))
            self.minimize = gui.add_dropdown("Minimise", tuple(MINIMIZE.values()),
                                             initial_value=MINIMIZE[int(spec.planner.minimize)])
            self.within = gui.add_checkbox("Within the opening", spec.planner.within_opening,
                                           hint="Pass anywhere in the central part of each "
                                                "opening instead of its centre")
            self.by_speed = gui.add_checkbox("Colour by speed", False,
                                             hint="The spline on viridis by speed (red where "
                                                  "it breaks the limits)")
        self.by_speed.on_update(self._on_by_speed)
        for h in (self.timing, self.limit_margin, self.speed, self.lap_time, self.alpha,
                  self.feasible,
                  self.degree, self.minimize, self.within):
            h.on_update(self._on_spec)

    def _build_race(self, gui: viser.GuiApi) -> None:
        with gui.add_folder("Race line", order=2.5, expand_by_default=False):
            self.race_pieces = gui.add_number(
                "Pieces per segment", RACE_PIECES, min=1, max=8, step=1,
                hint="Polynomial pieces between two gates (1: a quick preview)")
            self.race_start = gui.add_button(
                "Plan race line", icon=viser.Icon.BOLT,
                hint="The lap-time-optimal line within 95 % of the vehicle's limits, through "
                     "the gates anywhere in their openings; planned in the background (the "
                     "drone keeps flying), the flight switches to it when it is done")
            self.race_cancel = gui.add_button("Cancel", icon=viser.Icon.X, disabled=True)
            self.race_progress = gui.add_progress_bar(0.0, visible=False, animated=True)
            self.race_status = gui.add_markdown("")
        self.race_start.on_click(self._on_race)
        self.race_cancel.on_click(lambda _event: self.editor.cancel_race())

    def _on_race(self, event: viser.GuiEvent) -> None:
        try:
            started = self.editor.start_race(int(self.race_pieces.value), self._race_progress,
                                             self._race_done)
        except TrackDesignerError as exc:
            self.notify(event.client, "Race line refused", str(exc), True)
            return
        if not started:
            self.notify(event.client, "Race line", "a race line is already being planned",
                        True)
            return
        self.race_start.disabled = True
        self.race_cancel.disabled = False
        self._set(self.race_progress, "value", 0.0)
        self.race_progress.visible = True
        self.race_status.content = "planning the race line ..."

    def _race_progress(self, fraction: float, message: str) -> None:
        """From the race thread: the bar and the lap so far (a few updates per second)."""
        value = round(100.0 * fraction, 1)
        if abs(value - self.race_progress.value) >= 1.0:
            self._set(self.race_progress, "value", value)
            self.race_status.content = f"planning the race line: {message}"

    def _race_done(self, error: str | None, plan: Any) -> None:
        self.race_start.disabled = False
        self.race_cancel.disabled = True
        self.race_progress.visible = False
        if error is not None:
            self.race_status.content = f"race line: {error}"
            self.notify(None, "Race line", error, error != "cancelled")
            return
        lap = float(plan.trajectory.gate_times_s[-1])
        ok = "within the limits" if plan.feasibility.feasible else "NOT within the limits"
        self.race_status.content = (f"race line: lap **{lap:.2f} s**, {ok}; the drone flies "
                                    "it now (the next change plans the panel's timing again)")
        self.notify(None, "Race line", f"lap {lap:.2f} s: the flight switches to it", False)

    def _build_track(self, gui: viser.GuiApi, track: Track) -> None:
        with gui.add_folder("Track", order=2.8, expand_by_default=False):
            self.track_name = gui.add_text("Track name", track.name,
                                           hint="The track's name (saved in its file)")
            self.closed = gui.add_checkbox("Closed loop", track.closed,
                                           hint="Fly from the last gate back to the first")
            self.laps = gui.add_number("Laps", track.laps, min=1, max=MAX_LAPS, step=1)
            start = track.start
            self.has_start = gui.add_checkbox("Take off from a start pose", start is not None,
                                              hint="Off: the flight starts on the trajectory")
            self.start_position = gui.add_vector3(
                "Start position (m)", start.position if start else (0.0, 0.0, 0.0), step=0.1)
            self.start_yaw = gui.add_number(
                "Start yaw (°)", math.degrees(start.yaw_rad) if start else 0.0, step=0.1)
            self.history = gui.add_button_group("History", ("Undo", "Redo"),
                                                hint="Undo or redo a change of the track "
                                                     "(a drag, an edit, a file opened)")
        self.track_name.on_update(self._on_track_name)
        h: viser.GuiInputHandle[Any]
        for h in (self.closed, self.laps):
            h.on_update(self._on_course)
        for h in (self.has_start, self.start_position, self.start_yaw):
            h.on_update(self._on_start)
        self.history.on_click(self._on_history)

    # -- sync from the design (planner thread) --

    def sync(self, snap: DesignSnapshot) -> None:
        """Show ``snap``'s spec and track in the controls (no command is posted)."""
        spec, track = snap.spec, snap.track
        s = self._set
        s(self.controller, "value", next(k for k, v in CONTROLLERS.items()
                                         if v == spec.controller))
        s(self.mpc_horizon, "value", spec.mpc_horizon)
        s(self.mpc_rate, "value", spec.mpc_rate_hz)
        mpc = spec.controller == "mpc"
        s(self.mpc_horizon, "disabled", not mpc)
        s(self.mpc_rate, "disabled", not mpc)
        s(self.drag, "value", spec.drag_compensation)
        s(self.observer, "value", spec.disturbance_observer)
        s(self.ilc, "value", spec.ilc)
        s(self.wind, "value", tuple(spec.wind.mean_mps))
        s(self.gusts, "value", spec.wind.gust_std_mps)
        s(self.vehicle, "value", spec.vehicle)
        mode = timing_label(spec)
        if mode == TIMING_MODES[2]:
            s(self.lap_time, "value", spec.lap_time_s)
        elif mode == TIMING_MODES[3]:
            s(self.alpha, "value", spec.alpha)
        s(self.timing, "value", mode)
        s(self.limit_margin, "visible", mode == LIMITS_MODE)
        s(self.limit_margin, "value", spec.limit_margin)
        s(self.speed, "visible", mode in TIMING_MODES[:2])
        s(self.lap_time, "visible", mode == TIMING_MODES[2])
        s(self.alpha, "visible", mode == TIMING_MODES[3])
        s(self.speed, "value", spec.speed_mps)
        s(self.feasible, "value", spec.feasible)
        s(self.degree, "value", str(spec.planner.degree))
        s(self.minimize, "value", MINIMIZE[int(spec.planner.minimize)])
        s(self.within, "value", spec.planner.within_opening)
        s(self.track_name, "value", track.name)
        s(self.closed, "value", track.closed)
        s(self.laps, "value", track.laps)
        s(self.has_start, "value", track.start is not None)
        s(self.start_position, "disabled", track.start is None)
        s(self.start_yaw, "disabled", track.start is None)
        if track.start is not None:
            s(self.start_position, "value", tuple(round(x, 4) for x in track.start.position))
            s(self.start_yaw, "value", round(math.degrees(track.start.yaw_rad), 1) + 0.0)
        else:  # what switching the start on offers: under the trajectory's first point
            p0 = np.ravel(snap.plan.trajectory.evaluate(0.0))
            s(self.start_position, "value", (round(float(p0[0]), 3), round(float(p0[1]), 3), 0.0))

    # -- the user's changes (viser's thread pool) --

    def _on_play(self, event: viser.GuiEvent) -> None:
        flight = self.flight
        if flight is None:
            return
        if flight.paused:
            flight.resume()
        else:
            flight.pause()
        self._show_run_state(flight.paused, flight.time_scale)

    def _show_run_state(self, paused: bool, time_scale: float) -> None:
        """The Pause/Play button and the speed-up as the flight is (also when the REST API
        paused it or changed its time scale)."""
        label, icon = ("Play", viser.Icon.PLAYER_PLAY) if paused else \
            ("Pause", viser.Icon.PLAYER_PAUSE)
        if self.play.label != label:
            self.play.label, self.play.icon = label, icon
        # Only a change of the flight's own scale is shown (the REST API's): a snapshot taken
        # before the user's pick still carries the old scale and must not undo the pick.
        if time_scale == self._seen_scale:
            return
        self._seen_scale = time_scale
        shown = f"{time_scale:g}x"
        if shown in TIME_SCALES and self.time_scale.value != shown:
            self._set(self.time_scale, "value", shown)

    def _on_reset(self, event: viser.GuiEvent) -> None:
        if self.flight is not None:
            self.flight.reset()

    def _on_time_scale(self, event: viser.GuiEvent) -> None:
        if self._syncing or self.flight is None:
            return
        self.flight.set_time_scale(float(self.time_scale.value.rstrip("x")))

    def spec_from_controls(self) -> FlightSpec:
        """The spec the controls show (raises TrackDesignerError naming a bad value)."""
        base = self.editor.spec
        degree = int(self.degree.value)
        minimize = DERIVATIVE_NAMES[self.minimize.value]
        if minimize >= degree:  # e.g. snap on cubics: the highest derivative they have
            minimize = degree - 1
            self._set(self.minimize, "value", MINIMIZE[minimize])
        planner = PlannerOptions(degree=degree, minimize=minimize,
                                 continuity=continuity_for(degree),
                                 within_opening=bool(self.within.value),
                                 opening_fraction=base.planner.opening_fraction,
                                 min_gate_speed_mps=base.planner.min_gate_speed_mps,
                                 yaw=base.planner.yaw, hover=base.planner.hover)
        mode = self.timing.value
        wind = WindConfig(vec3(self.wind.value),
                          float(self.gusts.value), base.wind.gust_time_constant_s)
        horizon = self.mpc_horizon.value
        spec = replace(
            base, controller=CONTROLLERS[self.controller.value],
            speed_mps=float(self.speed.value), vehicle=self.vehicle.value, wind=wind,
            drag_compensation=bool(self.drag.value),
            disturbance_observer=bool(self.observer.value), ilc=bool(self.ilc.value),
            feasible=bool(self.feasible.value),
            planner=planner, optimize=mode in TIMING_MODES[1:4],
            timing_mode={TIMING_MODES[0]: "speed", LIMITS_MODE: "limits"}.get(mode, "optimize"),
            limit_margin=float(self.limit_margin.value),
            lap_time_s=float(self.lap_time.value) if mode == TIMING_MODES[2] else None,
            alpha=float(self.alpha.value) if mode == TIMING_MODES[3] else None,
            mpc_horizon=round(horizon) if math.isfinite(horizon) else horizon,
            mpc_rate_hz=float(self.mpc_rate.value))
        spec.timing()  # the timing's own checks, before it reaches the planner
        MPCConfig(horizon=spec.mpc_horizon, rate_hz=spec.mpc_rate_hz)
        return spec

    def _on_spec(self, event: viser.GuiEvent) -> None:
        if self._syncing:
            return
        try:
            spec = self.spec_from_controls()
        except TrackDesignerError as exc:
            self.notify(event.client, "Setting refused", str(exc), True)
            self.sync(self.editor.latest())
            return
        self.editor.post_spec(spec)

    def _on_by_speed(self, event: viser.GuiEvent) -> None:
        if self.on_colour_by_speed is not None:
            self.on_colour_by_speed(bool(self.by_speed.value))

    def _on_show_flown(self, event: viser.GuiEvent) -> None:
        if self.on_show_flown is not None:
            self.on_show_flown(bool(self.show_flown.value))

    def _on_track_name(self, event: viser.GuiEvent) -> None:
        if self._syncing:
            return
        name = self.track_name.value
        self.editor.post_edit("track name", lambda t: edits.rename_track(t, name))

    def _on_course(self, event: viser.GuiEvent) -> None:
        if self._syncing:
            return
        closed, laps = bool(self.closed.value), self.laps.value
        laps = round(laps) if math.isfinite(laps) else laps
        self.editor.post_edit("laps", lambda t: edits.set_course(t, closed=closed, laps=laps))

    def _on_start(self, event: viser.GuiEvent) -> None:
        if self._syncing:
            return
        position = tuple(float(x) for x in self.start_position.value)
        if not self.has_start.value:
            self.editor.post_edit("start pose", lambda t: edits.set_start(t, None))
            return
        if position[2] < 0.0:
            self.notify(event.client, "Setting refused",
                        f"start position: z must be >= 0 (the ground), got {position[2]:g}", True)
            self.sync(self.editor.latest())
            return
        yaw = math.radians(float(self.start_yaw.value))
        self.editor.post_edit("start pose",
                              lambda t: edits.set_start(t, position, yaw))

    def _on_history(self, event: viser.GuiEvent) -> None:
        undo = self.history.value == "Undo"
        done = self.editor.undo() if undo else self.editor.redo()
        if not done:
            self.notify(event.client, "Nothing to " + ("undo" if undo else "redo"), "", False)

    # -- live status (the render thread) --

    def update_live(self, data: Any) -> None:
        """Show the flight snapshot ``data`` (a /live/stream message) in the status and the
        plots; notify every browser of a crash or a finish (once per flight)."""
        number = int(data["flight"])
        if number != self._plot_flight:
            self._plot_flight = number
            self._plot.clear()
        t = data["t"]
        err, speed, thrust = (data.get("position_error_m"), data.get("speed_mps"),
                              data.get("thrust_n"))
        if t is not None and err is not None and speed is not None and thrust is not None:
            if not self._plot or t > self._plot[-1][0]:
                self._plot.append((float(t), float(err), float(speed), float(thrust)))
        if self._plot:
            arr = np.array(self._plot)
            arr = arr[arr[:, 0] >= arr[-1, 0] - PLOT_WINDOW_S]
            tt = arr[:, 0]
            self.plot_error.data = (tt, arr[:, 1])
            self.plot_speed.data = (tt, arr[:, 2])
            self.plot_thrust.data = (tt, arr[:, 3])
        self.status.content = status_text(data)
        if "paused" in data and "time_scale" in data:
            self._show_run_state(bool(data["paused"]), float(data["time_scale"]))
        if data["crashed"] and self._crash_flight != number:
            self._crash_flight = number
            words = crash_words(data)
            self.notify(None, "Crash", f"{words[:1].upper()}{words[1:]} at {(t or 0.0):.1f} s "
                        f"after {data['gates_passed']} of {data['gates_total']} gates", True)
        elif data["finished"] and self._finish_flight != number:
            self._finish_flight = number
            laps = ", ".join(f"{v:.2f}" for v in data["lap_times_s"] if v is not None)
            self.notify(None, "Finished", f"all {data['gates_total']} gates; lap times "
                        f"{laps} s", False)


def crash_words(data: Any) -> str:
    """What happened, in words: "hit the frame of G4", "hit pole 2", "hit the ground",
    "left the track's bounds" (from a /live/stream message's crash_reason and crash_detail)."""
    return summary.crash_words(data.get("crash_reason"), data.get("crash_detail"))


def status_text(data: Any) -> str:
    """The Live section's markdown of a /live/stream message."""
    t = data["t"] or 0.0
    laps = [v for v in data["lap_times_s"] if v is not None]
    lap_t = t - sum(laps) if not data["finished"] else (laps[-1] if laps else t)
    state = "paused" if data.get("paused") else (
        "crashed: " + crash_words(data) if data["crashed"] else
        "finished" if data["finished"] else "flying")
    lines = [
        f"**{data['track_name']}** · {data['controller'].upper()} · flight {data['flight']}"
        f" · {state}",
        f"Lap {data['lap']}/{data['laps']} · lap time **{lap_t:.2f} s** · total {t:.2f} s",
        f"Gates {data['gates_passed']}/{data['gates_total']}",
    ]
    if laps:
        lines.append("Laps: " + ", ".join(f"{v:.2f} s" for v in laps))
    scale = data.get("time_scale")
    if scale not in (None, 1.0):
        lines.append(f"Speed-up {scale:g}x")
    return "\n\n".join(lines)
