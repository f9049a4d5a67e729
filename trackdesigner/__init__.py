"""trackdesigner: drone-racing track design, minimum-snap planning and flat-model control.

The public API, re-exported here (imported on first use, so ``import trackdesigner`` and the
command line stay quick)::

    from trackdesigner import default_track, get_vehicle, plan_trajectory, simulate, TimingSpec

    track = default_track()                      # or load_track("course.json")
    racer = get_vehicle("racer")
    plan = plan_trajectory(track)                # as `trackdesigner solve`: within the
                                                 # racer's limits (also takes a file's path)
    fixed = plan_trajectory(track, timing=TimingSpec(speed_mps=9.0))   # constant 9 m/s
    result = simulate(track, plan.trajectory, racer, LQRController(racer))

``plan_trajectory`` plans with ``trackdesigner solve``'s defaults (the racer, within 90 % of
its limits); the planner alone is ``trackdesigner.core.planning.pipeline.plan_trajectory``.
Each name's home is the module in ``_EXPORTS``; ``__all__`` (and ``dir()``) lists them; the
layers are described in ``docs/architecture.md``.
"""

import importlib as _importlib
import typing as _typing

from trackdesigner import _numba_cache

_numba_cache.configure()  # before any kernel module imports numba

__version__ = "0.1.0"

_EXPORTS: dict[str, str] = {
    # the track
    "Track": "trackdesigner.core.track.model",
    "Gate": "trackdesigner.core.track.model",
    "StartPose": "trackdesigner.core.track.model",
    "default_track": "trackdesigner.io.builtin",
    "load_track": "trackdesigner.io.files",
    "save_track": "trackdesigner.io.files",
    # planning
    "plan_trajectory": "trackdesigner.app.public",  # the core planner with solve's defaults
    "TimingSpec": "trackdesigner.core.planning.pipeline",
    "PlanResult": "trackdesigner.core.planning.pipeline",
    "PlannerOptions": "trackdesigner.core.planning.minsnap",
    "MinSnapPlanner": "trackdesigner.core.planning.minsnap",
    "Trajectory": "trackdesigner.core.planning.trajectory",
    "check_feasibility": "trackdesigner.core.planning.feasibility",
    "load_trajectory": "trackdesigner.io.files",
    "save_trajectory": "trackdesigner.io.files",
    # the vehicle and its controllers
    "Vehicle": "trackdesigner.core.vehicle.params",
    "VehicleLimits": "trackdesigner.core.vehicle.params",
    "get_vehicle": "trackdesigner.core.vehicle.params",
    "LQRController": "trackdesigner.core.control.lqr",
    "MPCController": "trackdesigner.core.control.mpc",
    "MPCConfig": "trackdesigner.core.control.mpc",
    # simulation
    "simulate": "trackdesigner.core.sim.simulation",
    "Simulation": "trackdesigner.core.sim.simulation",
    "SimConfig": "trackdesigner.core.sim.simulation",
    "SimResult": "trackdesigner.core.sim.simulation",
    # errors
    "TrackDesignerError": "trackdesigner.core.errors",
    "InvalidTrackError": "trackdesigner.core.errors",
    "InvalidTrajectoryError": "trackdesigner.core.errors",
    "InvalidVehicleError": "trackdesigner.core.errors",
    "InvalidOptionError": "trackdesigner.core.errors",
    "PlanningError": "trackdesigner.core.errors",
}

__all__ = [
    "Gate",
    "InvalidOptionError",
    "InvalidTrackError",
    "InvalidTrajectoryError",
    "InvalidVehicleError",
    "LQRController",
    "MPCConfig",
    "MPCController",
    "MinSnapPlanner",
    "PlanResult",
    "PlannerOptions",
    "PlanningError",
    "SimConfig",
    "SimResult",
    "Simulation",
    "StartPose",
    "TimingSpec",
    "Track",
    "TrackDesignerError",
    "Trajectory",
    "Vehicle",
    "VehicleLimits",
    "__version__",
    "check_feasibility",
    "default_track",
    "get_vehicle",
    "load_track",
    "load_trajectory",
    "plan_trajectory",
    "save_track",
    "save_trajectory",
    "simulate",
]


def __getattr__(name: str) -> _typing.Any:
    """Import a public name from its home module on first use (PEP 562)."""
    home = _EXPORTS.get(name)
    if home is None:
        raise AttributeError(f"module 'trackdesigner' has no attribute {name!r}")
    value = getattr(_importlib.import_module(home), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """The public API only (``__all__``), not the module's helpers or submodules."""
    return sorted(__all__)


if _typing.TYPE_CHECKING:  # what the type checker sees (the same names, imported eagerly)
    from trackdesigner.app.public import plan_trajectory
    from trackdesigner.core.control.lqr import LQRController
    from trackdesigner.core.control.mpc import MPCConfig, MPCController
    from trackdesigner.core.errors import (
        InvalidOptionError,
        InvalidTrackError,
        InvalidTrajectoryError,
        InvalidVehicleError,
        PlanningError,
        TrackDesignerError,
    )
    from trackdesigner.core.planning.feasibility import check_feasibility
    from trackdesigner.core.planning.minsnap import MinSnapPlanner, PlannerOptions
    from trackdesigner.core.planning.pipeline import PlanResult, TimingSpec
    from trackdesigner.core.planning.trajectory import Trajectory
    from trackdesigner.core.sim.simulation import SimConfig, SimResult, Simulation, simulate
    from trackdesigner.core.track.model import Gate, StartPose, Track
    from trackdesigner.core.vehicle.params import Vehicle, VehicleLimits, get_vehicle
    from trackdesigner.io.builtin import default_track
    from trackdesigner.io.files import load_track, load_trajectory, save_track, save_trajectory
