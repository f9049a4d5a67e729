"""The package-level ``trackdesigner.plan_trajectory``: the planner with ``trackdesigner
solve``'s defaults.

:func:`trackdesigner.core.planning.pipeline.plan_trajectory` is the planner itself (no
vehicle unless given limits, a constant 8 m/s unless given a timing); the command line, the
REST API and the designer fill in a vehicle and plan within its limits. This wrapper does what
``trackdesigner solve`` does with no options, so that the Python API and the command line
agree, and it reads a track file when given a path.
"""

from __future__ import annotations

import os
from pathlib import Path

from trackdesigner.app.flight import FlightSpec, clearance_for
from trackdesigner.core.planning.clearance import ClearanceConfig
from trackdesigner.core.planning.minsnap import MinSnapPlanner, PlannerOptions
from trackdesigner.core.planning.pipeline import PlanResult, TimingSpec
from trackdesigner.core.planning.pipeline import plan_trajectory as _plan
from trackdesigner.core.planning.race import Progress
from trackdesigner.core.track.model import Track
from trackdesigner.core.vehicle.params import PRESETS, Vehicle, VehicleLimits
from trackdesigner.io.files import load_track
from trackdesigner.io.vehicle_files import load_vehicle

DEFAULT_VEHICLE = "racer"  # trackdesigner solve's --vehicle default


def _track(track: object) -> Track:
    if isinstance(track, Track):
        return track
    if isinstance(track, str | os.PathLike):
        return load_track(Path(track))
    raise TypeError(f"plan_trajectory: track must be a Track or the path of a track file "
                    f"(.json, .yaml, .toml), got {type(track).__name__}; e.g. "
                    f"plan_trajectory(load_track('course.json')) or plan_trajectory('course.json')")


def _vehicle(vehicle: object) -> Vehicle:
    if isinstance(vehicle, Vehicle):
        return vehicle
    if isinstance(vehicle, str | os.PathLike):
        return load_vehicle(vehicle if isinstance(vehicle, str) else Path(vehicle))
    names = ", ".join(repr(name) for name in PRESETS)
    raise TypeError(f"plan_trajectory: vehicle must be a Vehicle, a preset name ({names}) or "
                    f"a vehicle .json file, got {type(vehicle).__name__}")


def plan_trajectory(track: Track | str | os.PathLike[str], options: PlannerOptions | None = None,
                    timing: TimingSpec | None = None, *,
                    vehicle: Vehicle | str | os.PathLike[str] = DEFAULT_VEHICLE,
                    limits: VehicleLimits | None = None, make_feasible: bool = False,
                    planner: MinSnapPlanner | None = None,
                    clearance: ClearanceConfig | None = None, repair: bool = True,
                    progress: Progress | None = None) -> PlanResult:
    """Plan the minimum-snap trajectory through ``track``, by default as ``trackdesigner
    solve`` does: within 90 % of the racer's limits, segment by segment, braking to a hover
    after the last passage, checked against the limits and the track's geometry.

    Args:
        track: The course: a :class:`~trackdesigner.Track`, or the path of a track file
            (``trackdesigner/track@1`` .json, FlightGoggles .yaml with its gate library
            beside it, lsy .toml), read with :func:`~trackdesigner.load_track`.
        options: Planner options; default ``PlannerOptions(hover=True)`` with the heading
            that ``--yaw auto`` picks for ``vehicle`` (``solve``'s defaults). Not with
            ``planner`` (its options are used).
        timing: How the durations are chosen; default ``TimingSpec(mode="limits")``, the
            fastest durations within ``limit_margin`` (0.9) of the limits (``solve
            --within-limits``). ``TimingSpec(speed_mps=8.0)`` is the paper's constant speed.
        vehicle: Whose limits to plan to and check against, and whose size the geometric
            check uses: a :class:`~trackdesigner.Vehicle`, a preset name (``"racer"``, the
            default; ``"crazyflie"``, ``"cpc"``) or a vehicle .json file.
        limits: Limits to use instead of ``vehicle.limits``.
        make_feasible: Stretch the timing uniformly until the limits are met (``--feasible``).
        planner: A planner to reuse (keeps its warm-started workspaces).
        clearance: The geometric check's drone radius and margin (default: ``vehicle``'s,
            as the simulator's referee).
        repair: Move the path off the ground, frames and obstacles where it hits them.
        progress: The race line's progress callback (``TimingSpec(mode="race")`` only).

    Returns:
        The :class:`~trackdesigner.PlanResult`: ``trajectory`` (world frame, m, s), its
        ``feasibility`` report and, with the default timing, ``limits_timing``.

    Raises:
        TypeError: ``track`` or ``vehicle`` of another type. InvalidTrackError /
        InvalidVehicleError: a file that cannot be read (naming it). InvalidOptionError,
        PlanningError: as the core planner.

    Without a vehicle, :func:`trackdesigner.core.planning.pipeline.plan_trajectory` is the
    planner alone (no limits unless given, a constant 8 m/s unless given a timing).
    """
    track = _track(track)
    v = _vehicle(vehicle)
    limits = v.limits if limits is None else limits
    if options is None and planner is None:
        options = FlightSpec().planner_options(limits)  # solve's: hover, --yaw auto
    return _plan(track, options, timing if timing is not None else TimingSpec(mode="limits"),
                 limits=limits, make_feasible=make_feasible, planner=planner,
                 clearance=clearance if clearance is not None else clearance_for(v),
                 repair=repair, progress=progress)
