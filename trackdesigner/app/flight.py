"""Setting up a flight, once for the CLI, the REST API and the designer.

:class:`FlightSpec` says what to fly as plain values (the command line's options, a REST
request, the designer's panel); :func:`plan_flight` plans its trajectory into a :class:`Plan`;
:func:`build_controller` and :func:`new_simulation` make the outer controller and the closed
loop (:func:`sim_config`: the disturbances, time limit and referee). :func:`checked` adds the
feasibility check to a plan that has none.

The defaults live where they belong and are only referred to here: the LQR's rate
(``core.control.lqr.LQR_RATE_HZ``), the MPC's horizon and rate (``core.control.mpc.MPCConfig``),
the speed (``core.planning.pipeline.DEFAULT_SPEED_MPS``), the gate frame
(``core.sim.referee.RaceConfig``); the referee's drone radius is :func:`drone_radius_m`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, TypeVar

import numpy as np

from trackdesigner.core.control.ilc import ILCConfig
from trackdesigner.core.control.lqr import LQR_RATE_HZ, LQRController
from trackdesigner.core.control.mpc import MPCConfig, MPCController
from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.planning.clearance import ClearanceConfig
from trackdesigner.core.planning.feasibility import FeasibilityReport, check_feasibility
from trackdesigner.core.planning.minsnap import MinSnapPlanner, PlannerOptions
from trackdesigner.core.planning.pipeline import (
    DEFAULT_LIMIT_MARGIN,
    DEFAULT_SPEED_MPS,
    PlanResult,
    TimingSpec,
    plan_trajectory,
)
from trackdesigner.core.planning.race import RACE_PIECES, Progress, RaceLine
from trackdesigner.core.planning.timing import LimitsTimingResult, Status
from trackdesigner.core.planning.trajectory import DERIVATIVE_NAMES, Trajectory
from trackdesigner.core.planning.yaw import resolve_yaw
from trackdesigner.core.sim.disturbances import NoiseConfig, WindConfig
from trackdesigner.core.sim.referee import RaceConfig
from trackdesigner.core.sim.simulation import SimConfig, Simulation
from trackdesigner.core.track.model import Track
from trackdesigner.core.vehicle.params import Vehicle, VehicleLimits, get_vehicle

DERIVATIVE_LABELS = {order: name for name, order in DERIVATIVE_NAMES.items()}
MAX_FLIGHT_S = 300.0  # longest flight the server simulates (memory of the log)
DRONE_RADIUS_ARMS = 2.0  # the referee's drone radius, in arm lengths

Controller = LQRController | MPCController


@dataclass(frozen=True)
class FlightSpec:
    """What to fly, as plain values (no pydantic or argparse past the interfaces).

    ``timing_mode`` is ``"limits"`` by default (the fastest durations, segment by segment,
    within ``limit_margin`` of the vehicle's limits), ``"speed"`` (constant ``speed_mps``, the
    paper's), ``"optimize"`` (``optimize=True`` sets it) or ``"race"`` (the race line, with
    ``pieces`` per gate segment and the gates as sets or, ``race_gates="centre"``, their
    centres). The REST API sets ``controller`` to
    ``feasible`` and the timing; the designer's panel also sets the planner options, the
    timing (``optimize`` with at most one of ``alpha`` / ``lap_time_s``; with neither,
    ``speed_mps`` is the target mean speed) and the MPC's horizon (steps) and
    rate (Hz). The command line sets every field: also the LQR's rate, the state noise, the
    time limit (``duration_s``; None: the trajectory's duration plus
    ``SimConfig.extra_time_s``) and the gates' frame border. ``vehicle`` names a preset (the
    CLI's may be a vehicle file, which it reads and hands to :func:`plan_flight`).
    """

    controller: str = "mpc"
    speed_mps: float = DEFAULT_SPEED_MPS
    vehicle: str = "racer"
    wind: WindConfig = field(default_factory=WindConfig)
    seed: int = 0
    drag_compensation: bool = True
    disturbance_observer: bool = True
    ilc: bool = False
    feasible: bool = False
    planner: PlannerOptions = field(default_factory=lambda: PlannerOptions(hover=True))
    optimize: bool = False
    alpha: float | None = None
    lap_time_s: float | None = None
    mpc_horizon: int = MPCConfig.horizon
    mpc_rate_hz: float = MPCConfig.rate_hz
    lqr_rate_hz: float = LQR_RATE_HZ
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    duration_s: float | None = None
    frame_border_m: float | None = RaceConfig.frame_border_m
    timing_mode: str = "limits"
    limit_margin: float = DEFAULT_LIMIT_MARGIN
    auto_yaw: bool = True
    pieces: int = RACE_PIECES
    race_gates: str = "set"

    def __post_init__(self) -> None:
        if self.optimize and self.timing_mode != "optimize":
            object.__setattr__(self, "timing_mode", "optimize")
        elif self.timing_mode == "optimize":
            object.__setattr__(self, "optimize", True)

    def timing(self) -> TimingSpec:
        """The planner's timing (raises InvalidOptionError naming a bad combination)."""
        return TimingSpec(speed_mps=self.speed_mps, optimize=self.optimize, alpha=self.alpha,
                          lap_time_s=self.lap_time_s,
                          mode="optimize" if self.optimize else self.timing_mode,
                          limit_margin=self.limit_margin, pieces=self.pieces,
                          passage=self.race_gates)

    def planner_options(self, limits: VehicleLimits) -> PlannerOptions:
        """The planner options to fly with ``limits``: ``planner``, whose ``"forward"`` yaw
        becomes ``"zero"`` (a fixed heading) with ``auto_yaw`` where the vehicle cannot turn
        its heading fast enough (:func:`~trackdesigner.core.planning.yaw.resolve_yaw`)."""
        o = self.planner
        if not self.auto_yaw or o.yaw != "forward":
            return o
        yaw = resolve_yaw("auto", limits.max_yaw_rate_rad_s)
        return o if yaw == o.yaw else replace(o, yaw=yaw)

    def mpc_config(self) -> MPCConfig:
        """The MPC's settings (its weights are MPCConfig's; raises InvalidOptionError)."""
        return MPCConfig(horizon=self.mpc_horizon, rate_hz=self.mpc_rate_hz,
                         drag_compensation=self.drag_compensation,
                         disturbance_observer=self.disturbance_observer)

    def flight_key(self) -> tuple[Any, ...]:
        """What the flight depends on beyond the trajectory: a change restarts the flight."""
        return (self.controller, self.vehicle, self.wind, self.seed, self.drag_compensation,
                self.disturbance_observer, self.ilc, self.mpc_horizon, self.mpc_rate_hz,
                self.lqr_rate_hz, self.noise, self.duration_s, self.frame_border_m)

    def to_dict(self) -> dict[str, Any]:
        """The REST view (``GET /live``)."""
        w, o = self.wind, self.planner
        return {"controller": self.controller, "speed": self.speed_mps, "vehicle": self.vehicle,
                "wind": {"mean": list(w.mean_mps), "gust_std": w.gust_std_mps,
                         "tau": w.gust_time_constant_s},
                "seed": self.seed, "drag_compensation": self.drag_compensation,
                "disturbance_observer": self.disturbance_observer, "ilc": self.ilc,
                "stretch_to_limits": self.feasible,
                "planner": {"degree": o.degree, "minimize": DERIVATIVE_LABELS[o.minimize],
                            "within_opening": o.within_opening,
                            "yaw": "auto" if self.auto_yaw and o.yaw == "forward" else o.yaw,
                            "hover": o.hover},
                "optimize": self.optimize, "alpha": self.alpha, "lap_time_s": self.lap_time_s,
                "mpc_horizon": self.mpc_horizon, "mpc_rate_hz": self.mpc_rate_hz,
                "timing": self.timing_mode, "limit_margin": self.limit_margin,
                "pieces": self.pieces}


@dataclass(frozen=True, eq=False)
class Plan:
    """A planned flight: the track, the vehicle, the trajectory to follow, its check against
    the vehicle's limits and, with the "limits" timing, that timing's record (its lap against
    the best constant speed's)."""

    track: Track
    vehicle: Vehicle
    trajectory: Trajectory
    spec: FlightSpec
    feasibility: FeasibilityReport | None = None
    limits_timing: LimitsTimingResult | None = None
    race: RaceLine | None = None


def plan_trajectory_for(track: Track, spec: FlightSpec, limits: VehicleLimits, *,
                        planner: MinSnapPlanner | None = None, check: bool = True,
                        clearance: ClearanceConfig | None = None,
                        progress: Progress | None = None,
                        status: Status | None = None) -> PlanResult:
    """The planner's run for ``spec`` (its options and timing; with ``spec.feasible`` the
    timing stretched to ``limits``). ``check=False`` leaves the feasibility check to
    :func:`checked` unless the stretch or the ``"limits"`` timing needs it; ``planner``: a
    kept planner to warm-start (its options must be ``spec.planner_options(limits)``);
    ``progress``: the race line's progress callback; ``status``: the planning's (every
    round of the within-limits timing, the repair, the retries)."""
    return plan_trajectory(track, spec.planner_options(limits), spec.timing(),
                           limits=limits if check or spec.feasible
                           or spec.timing_mode in ("limits", "race") else None,
                           make_feasible=spec.feasible, planner=planner,
                           clearance=clearance, progress=progress, status=status)


def flight_duration_s(spec: FlightSpec, trajectory: Trajectory) -> float:
    """How long the simulation of ``trajectory`` runs (as :class:`Simulation` computes it)."""
    if spec.duration_s is not None:
        return spec.duration_s
    return trajectory.duration_s + SimConfig.extra_time_s


def plan_flight(track: Track, spec: FlightSpec, max_flight_s: float | None = MAX_FLIGHT_S,
                planner: MinSnapPlanner | None = None, check: bool = True, *,
                vehicle: Vehicle | None = None, progress: Progress | None = None,
                status: Status | None = None) -> Plan:
    """Plan ``spec``'s trajectory through ``track``; raises TrackDesignerError (planning,
    options) with the reason.

    ``max_flight_s``: the longest flight allowed (None: any; the default is the server's);
    ``planner``: a kept planner to warm-start (its options must be
    ``spec.planner_options(vehicle.limits)``);
    ``check=False`` leaves the feasibility check to :func:`checked` (unless ``spec.feasible``
    needs it to stretch the timing); ``vehicle``: the vehicle to fly (default: the preset
    ``spec.vehicle`` names); ``progress``: the race line's progress callback; ``status``:
    the other planning steps' (:data:`~trackdesigner.core.planning.timing.Status`).
    """
    vehicle = vehicle if vehicle is not None else get_vehicle(spec.vehicle)
    result = plan_trajectory_for(track, spec, vehicle.limits, planner=planner, check=check,
                                 clearance=clearance_for(vehicle), progress=progress,
                                 status=status)
    duration = flight_duration_s(spec, result.trajectory)
    if max_flight_s is not None and not duration <= max_flight_s:
        raise InvalidOptionError(
            f"the flight would last {duration:.0f} s; the server simulates at most "
            f"{max_flight_s:.0f} s (fly faster or fewer laps)")
    return Plan(track, vehicle, result.trajectory, spec, result.feasibility,
                result.limits_timing, result.race)


_Planned = TypeVar("_Planned", Plan, PlanResult)


def checked(plan: _Planned, limits: VehicleLimits | None = None, *, track: Track | None = None,
            clearance: ClearanceConfig | None = None) -> _Planned:
    """``plan`` with its feasibility report (the limits and the track's geometry): itself if
    it has one. A :class:`Plan` knows its vehicle and track; a planner's ``PlanResult`` needs
    the ``limits`` and the ``track`` (and the ``clearance``, default the racer-size one)."""
    if plan.feasibility is not None:
        return plan
    if isinstance(plan, Plan):
        limits = plan.vehicle.limits if limits is None else limits
        track = plan.track
        clearance = clearance or clearance_for(plan.vehicle)
    elif limits is None or track is None:
        raise TypeError("a PlanResult is checked against given limits and track")
    return replace(plan, feasibility=check_feasibility(plan.trajectory, limits, track=track,
                                                       clearance=clearance))


def clearance_for(vehicle: Vehicle) -> ClearanceConfig:
    """The geometric check's drone: the referee's radius (:func:`drone_radius_m`)."""
    return ClearanceConfig(drone_radius_m=drone_radius_m(vehicle))


def build_controller(vehicle: Vehicle, spec: FlightSpec) -> Controller:
    """The outer controller ``spec`` names: the LQR at ``spec.lqr_rate_hz``, the MPC at
    ``spec``'s horizon and rate."""
    if spec.controller == "lqr":
        return LQRController(vehicle, spec.lqr_rate_hz, drag_compensation=spec.drag_compensation,
                             disturbance_observer=spec.disturbance_observer)
    if spec.controller == "mpc":
        return MPCController(vehicle, spec.mpc_config())
    raise InvalidOptionError(f"unknown controller {spec.controller!r} (lqr, mpc)")


def drone_radius_m(vehicle: Vehicle) -> float:
    """The radius the referee gives the drone: two arm lengths (rotors and guards)."""
    return DRONE_RADIUS_ARMS * vehicle.arm_length_m


def sim_config(spec: FlightSpec, vehicle: Vehicle, *, log: bool = True) -> SimConfig:
    """The simulation's settings: ``spec``'s disturbances, time limit and gate frame, the
    referee's :func:`drone_radius_m`; ``log``: keep the per-step flight log."""
    return SimConfig(duration_s=spec.duration_s, wind=spec.wind, noise=spec.noise,
                     race=RaceConfig(frame_border_m=spec.frame_border_m,
                                     drone_radius_m=drone_radius_m(vehicle)),
                     log=log)


def new_simulation(plan: Plan, *, log_flight: bool = True,
                   controller: Controller | None = None,
                   plant: Vehicle | None = None) -> Simulation:
    """A fresh flight of ``plan`` from the start, its generator seeded with ``spec.seed``
    (``controller``: one to reuse, else :func:`build_controller`'s; ``plant``: the vehicle
    that really flies when it is not the planned one, e.g. a sweep's mass error)."""
    spec, vehicle = plan.spec, plan.vehicle
    config = sim_config(spec, vehicle, log=log_flight)
    ctrl = controller if controller is not None else build_controller(vehicle, spec)
    return Simulation(plan.track, plan.trajectory, vehicle, ctrl,
                      config, np.random.default_rng(spec.seed),
                      ilc=ILCConfig() if spec.ilc else None, plant=plant)
