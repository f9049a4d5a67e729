"""Randomised sweeps: the same flight, many times, each with its own perturbed gates, vehicle
mass, wind direction and disturbance seed.

:class:`SweepSpec` says what to sweep (the nominal track and :class:`~.flight.FlightSpec`,
how many runs, the seed and the :class:`Perturbation` ranges); :func:`draw` makes run
``index``'s perturbations from ``np.random.default_rng([seed, index])`` alone, so a run's
result depends only on the spec and its index: the same whichever backend, worker or order
ran it (every record field but ``wall_time_s``). :func:`run_one` plans and flies one run;
:func:`run_sweep` runs them all (in-process, in a local process pool or on a Ray cluster) and
:func:`summarize` aggregates them.

The perturbations, per run (the anchor: lsy_drone_racing's "level 2" randomisation, gates
+-0.15 m in x and y, +-0.1 m in z, yaw +-0.2 rad = 11.5 deg, uniform):

- every gate's centre moves by a uniform offset in [-xy, xy] along world x and y and
  [-z, z] along world z, and turns by a uniform angle in [-yaw, yaw] degrees about the world
  z axis through its centre. A gate is never moved lower than both its nominal height and
  the height at which its opening's lowest point is ``MIN_OPENING_HEIGHT_M`` above the ground
  (the draw records the offset applied, after that clip). The start pose is not perturbed;
- the vehicle that flies weighs ``factor`` x the nominal mass, ``factor`` uniform in
  [1 - pct/100, 1 + pct/100]; the planner and the controllers keep the nominal model (the
  mass error is a model error the disturbance observer must absorb);
- the mean wind keeps its speed and vertical component and blows from a random direction per
  run (its horizontal part turned about world z by a uniform azimuth in [0, 360) deg); the
  gusts and the state noise are drawn from the run's own flight seed.

The planner knows the perturbed track (it plans through the gates where they are): the
sweep measures how well the flight tracks a plan under model errors and disturbances, not how
a plan for the nominal track copes with moved gates.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from trackdesigner.app.flight import MAX_FLIGHT_S, FlightSpec, new_simulation, plan_flight
from trackdesigner.core.errors import InvalidOptionError, InvalidVehicleError, TrackDesignerError
from trackdesigner.core.geometry.frames import quat_from_rotmat, rotmat_from_quat
from trackdesigner.core.sim.disturbances import bounded_number
from trackdesigner.core.track.checks import vertical_reach_m
from trackdesigner.core.track.model import Gate, Track
from trackdesigner.core.vehicle.params import Vehicle, get_vehicle

MAX_RUNS = 100_000
MAX_GATE_XY_M = 5.0
MAX_GATE_Z_M = 2.0
MAX_GATE_YAW_DEG = 180.0
MAX_MASS_PCT = 50.0
MIN_OPENING_HEIGHT_M = 0.1  # a perturbed gate's opening stays this far above the ground
LSY_LEVEL2_GATE_XY_M = 0.15
LSY_LEVEL2_GATE_Z_M = 0.1
LSY_LEVEL2_GATE_YAW_DEG = math.degrees(0.2)
FLIGHT_SEED_MAX = 2**31 - 1
BACKENDS = ("process", "ray")
RAY_INSTALL_HINT = 'pip install "trackdesigner[ray]"'
OUTCOMES = ("finished", "crashed", "missed_gate", "time_limit", "plan_failed")

Progress = Callable[[int, int], object]


@dataclass(frozen=True)
class Perturbation:
    """The ranges of a sweep's uniform draws (0: that quantity is not perturbed).

    Attributes:
        gate_xy_m: Each gate's centre moves up to this far along world x and along world y, m.
        gate_z_m: ... and up to this far along world z, m.
        gate_yaw_deg: Each gate turns up to this far about world z, degrees.
        mass_pct: The flying vehicle's mass is off by up to this many percent.
    """

    gate_xy_m: float = 0.0
    gate_z_m: float = 0.0
    gate_yaw_deg: float = 0.0
    mass_pct: float = 0.0

    def __post_init__(self) -> None:
        for name, option, limit, unit in (
                ("gate_xy_m", "--perturb-gates XY (gate_xy_m)", MAX_GATE_XY_M, "m"),
                ("gate_z_m", "--perturb-gates Z (gate_z_m)", MAX_GATE_Z_M, "m"),
                ("gate_yaw_deg", "--perturb-gates YAW_DEG (gate_yaw_deg)", MAX_GATE_YAW_DEG,
                 "deg"),
                ("mass_pct", "--perturb-mass (mass_pct)", MAX_MASS_PCT, "%")):
            object.__setattr__(self, name, bounded_number(option, getattr(self, name), limit, unit))

    @classmethod
    def lsy_level2(cls, mass_pct: float = 0.0) -> Perturbation:
        """lsy_drone_racing's level 2 gate randomisation (+-0.15 m xy, +-0.1 m z,
        +-0.2 rad yaw)."""
        return cls(LSY_LEVEL2_GATE_XY_M, LSY_LEVEL2_GATE_Z_M, LSY_LEVEL2_GATE_YAW_DEG, mass_pct)

    def to_dict(self) -> dict[str, float]:
        return {"gate_xy_m": self.gate_xy_m, "gate_z_m": self.gate_z_m,
                "gate_yaw_deg": self.gate_yaw_deg, "mass_pct": self.mass_pct}


@dataclass(frozen=True)
class SweepSpec:
    """What to sweep: ``runs`` flights of ``flight`` through ``track``, each perturbed by
    :func:`draw` from ``seed`` and its index (``flight.seed`` and the direction of
    ``flight.wind``'s mean are replaced per run). ``vehicle``: the vehicle to plan and fly
    (None: the preset ``flight.vehicle`` names; the CLI passes the one it read from a file);
    ``max_flight_s``: the longest flight a run may plan (longer: ``plan_failed``; None: any).
    """

    track: Track
    flight: FlightSpec = field(default_factory=FlightSpec)
    runs: int = 100
    seed: int = 0
    perturbation: Perturbation = field(default_factory=Perturbation)
    max_flight_s: float | None = MAX_FLIGHT_S
    vehicle: Vehicle | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.track, Track):
            raise InvalidOptionError("track must be a Track")
        if not isinstance(self.flight, FlightSpec):
            raise InvalidOptionError("flight must be a FlightSpec")
        if not isinstance(self.perturbation, Perturbation):
            raise InvalidOptionError("perturbation must be a Perturbation")
        for name, value, low, high in (("--runs (runs)", self.runs, 1, MAX_RUNS),
                                       ("--seed (seed)", self.seed, 0, 2**63 - 1)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise InvalidOptionError(f"{name} must be an integer, got "
                                         f"{type(value).__name__}")
            if not low <= int(value) <= high:
                raise InvalidOptionError(f"{name} must be {low}-{high}, got {value}")
        object.__setattr__(self, "runs", int(self.runs))
        object.__setattr__(self, "seed", int(self.seed))
        if self.max_flight_s is not None and not (math.isfinite(self.max_flight_s)
                                                  and self.max_flight_s > 0):
            raise InvalidOptionError(f"max_flight_s must be positive, got {self.max_flight_s}")

    def nominal_vehicle(self) -> Vehicle:
        """The vehicle the runs plan for (``vehicle``, else the preset ``flight`` names)."""
        return self.vehicle if self.vehicle is not None else get_vehicle(self.flight.vehicle)

    def check(self) -> None:
        """Refuse, before any run, a mass range the vehicle cannot fly: the heaviest and the
        lightest plant must still hover (InvalidOptionError naming --perturb-mass)."""
        vehicle = self.nominal_vehicle()
        pct = self.perturbation.mass_pct
        for factor in (1.0 + pct / 100.0, 1.0 - pct / 100.0):
            try:
                replace(vehicle, mass_kg=factor * vehicle.mass_kg)
            except InvalidVehicleError as exc:
                raise InvalidOptionError(
                    f"--perturb-mass (mass_pct) {pct:g} %: {vehicle.name} at "
                    f"{factor * vehicle.mass_kg:.3g} kg cannot fly ({exc})") from None


@dataclass(frozen=True)
class RunDraw:
    """Run ``index``'s perturbations (world frame): each gate's centre offset (m) and turn
    about world z (deg), the flying vehicle's mass factor, the mean wind (m/s) and the seed of
    the run's gusts and noise."""

    index: int
    gate_offsets_m: tuple[tuple[float, float, float], ...]
    gate_yaw_deg: tuple[float, ...]
    mass_factor: float
    wind_mps: tuple[float, float, float]
    flight_seed: int

    def to_dict(self) -> dict[str, Any]:
        return {"gate_offsets_m": [list(o) for o in self.gate_offsets_m],
                "gate_yaw_deg": list(self.gate_yaw_deg), "mass_factor": self.mass_factor,
                "wind_mps": list(self.wind_mps), "flight_seed": self.flight_seed}


def gate_floor_z(gate: Gate) -> float:
    """The lowest centre height (m) at which ``gate``'s opening (a sphere: the sphere) stays
    ``MIN_OPENING_HEIGHT_M`` above the ground; a turn about world z leaves it unchanged."""
    return vertical_reach_m(gate) + MIN_OPENING_HEIGHT_M


def draw(spec: SweepSpec, index: int) -> RunDraw:
    """Run ``index``'s perturbations, from ``np.random.default_rng([spec.seed, index])``
    alone (drawn in a fixed order whatever the ranges: the gate offsets, the gate turns, the
    mass factor, the wind azimuth, the flight seed)."""
    if isinstance(index, bool) or not isinstance(index, int | np.integer) or index < 0:
        raise InvalidOptionError(f"run index must be a non-negative integer, got {index!r}")
    p = spec.perturbation
    rng = np.random.default_rng([spec.seed, int(index)])
    n = len(spec.track.gates)
    offsets = rng.uniform(-1.0, 1.0, (n, 3)) * np.array([p.gate_xy_m, p.gate_xy_m, p.gate_z_m])
    yaws = rng.uniform(-1.0, 1.0, n) * p.gate_yaw_deg
    mass_factor = 1.0 + float(rng.uniform(-1.0, 1.0)) * p.mass_pct / 100.0
    azimuth = float(rng.uniform(0.0, 2.0 * math.pi))
    flight_seed = int(rng.integers(FLIGHT_SEED_MAX))
    for i, gate in enumerate(spec.track.gates):  # never below the floor (unless it is already)
        z = gate.position[2]
        new_z = max(z + offsets[i, 2], min(z, gate_floor_z(gate)))
        offsets[i, 2] = new_z - z
    vx, vy, vz = spec.flight.wind.mean_mps
    c, s = math.cos(azimuth), math.sin(azimuth)
    wind = (c * vx - s * vy, s * vx + c * vy, float(vz))
    return RunDraw(int(index),
                   tuple((float(a), float(b), float(d)) for a, b, d in offsets),
                   tuple(float(y) for y in yaws), float(mass_factor),
                   (float(wind[0]), float(wind[1]), float(wind[2])), flight_seed)


def _yawed(q_wxyz: Sequence[float], yaw_deg: float) -> tuple[float, float, float, float]:
    """``q_wxyz`` turned by ``yaw_deg`` about the world z axis (R' = Rz R)."""
    if yaw_deg == 0.0:
        return (float(q_wxyz[0]), float(q_wxyz[1]), float(q_wxyz[2]), float(q_wxyz[3]))
    a = math.radians(yaw_deg)
    rz = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0],
                   [0.0, 0.0, 1.0]])
    q = quat_from_rotmat(rz @ rotmat_from_quat(q_wxyz))
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def perturbed_track(track: Track, d: RunDraw) -> Track:
    """``track`` with ``d``'s gate offsets and turns applied (start, obstacles, arena
    unchanged)."""
    if len(d.gate_offsets_m) != len(track.gates):
        raise InvalidOptionError(f"the draw has {len(d.gate_offsets_m)} gates, the track "
                                 f"{len(track.gates)}")
    gates = []
    for g, off, yaw in zip(track.gates, d.gate_offsets_m, d.gate_yaw_deg, strict=True):
        pos = (g.position[0] + off[0], g.position[1] + off[1], g.position[2] + off[2])
        gates.append(replace(g, position=pos, quaternion_wxyz=_yawed(g.quaternion_wxyz, yaw)))
    return replace(track, gates=tuple(gates))


def _num(x: Any) -> float | None:
    """A finite float, else None (JSON has no NaN)."""
    if x is None:
        return None
    v = float(x)
    return v if math.isfinite(v) else None


def _unflyable(plan: Any) -> str | None:
    """Why ``plan``'s path is refused (its first geometric contact), None when flyable."""
    rep = plan.feasibility
    if rep is None or rep.flyable is not False:
        return None
    contacts = [v for v in rep.violations if v.kind.is_geometric]
    if not contacts:
        return "the planned path is not flyable"
    more = f" (and {len(contacts) - 1} more)" if len(contacts) > 1 else ""
    return f"the planned path is not flyable: it {contacts[0].describe()}{more}"


def run_one(spec: SweepSpec, index: int) -> dict[str, Any]:
    """Plan and fly run ``index`` of ``spec``: a JSON-ready record (floats, lists, None).

    Keys: ``index``, ``draw`` (:meth:`RunDraw.to_dict`), ``outcome`` (finished, crashed,
    missed_gate, time_limit, or plan_failed: the planner refused the perturbed track or its
    path is not flyable; ``message`` says why), ``crash_reason``, ``crash_detail``,
    ``crash_position_m`` ([x, y, z] world, of the drone when it crashed) and
    ``crash_time_s`` (None unless crashed), ``gates_passed``, ``gates_total``,
    ``lap_time_s`` (the last passage's time, when finished), ``sim_time_s``,
    ``rmse_position_m``, ``lap_rmse_position_m`` (per lap), ``max_position_error_m``,
    ``wall_time_s`` (the only field that is not reproducible)."""
    t0 = time.perf_counter()
    d = draw(spec, index)
    record: dict[str, Any] = {
        "index": d.index, "draw": d.to_dict(), "outcome": "plan_failed", "message": None,
        "crash_reason": None, "crash_detail": None, "crash_position_m": None,
        "crash_time_s": None, "gates_passed": 0, "gates_total": len(spec.track.passages),
        "lap_time_s": None, "sim_time_s": None, "rmse_position_m": None,
        "lap_rmse_position_m": None, "max_position_error_m": None, "wall_time_s": None,
    }
    vehicle = spec.nominal_vehicle()
    flight = replace(spec.flight, seed=d.flight_seed,
                     wind=replace(spec.flight.wind, mean_mps=d.wind_mps))
    try:
        plan = plan_flight(perturbed_track(spec.track, d), flight,
                           max_flight_s=spec.max_flight_s, vehicle=vehicle)
        refused = _unflyable(plan)
        plant = replace(vehicle, mass_kg=d.mass_factor * vehicle.mass_kg)
    except TrackDesignerError as exc:
        refused = str(exc) or type(exc).__name__
    if refused is not None:
        record["message"] = refused
        record["wall_time_s"] = time.perf_counter() - t0
        return record
    sim = new_simulation(plan, log_flight=False, plant=plant)
    result = sim.run()
    m: dict[str, Any] = dict(result.metrics)
    record.update({
        "outcome": str(m["outcome"]), "crash_reason": m["crash_reason"],
        "crash_detail": m["crash_detail"], "gates_passed": int(result.gates_passed),
        "gates_total": int(result.gates_total), "sim_time_s": _num(m["sim_time_s"]),
        "rmse_position_m": _num(m["rmse_position_m"]),
        "lap_rmse_position_m": [_num(x) for x in m["lap_rmse_position_m"]],
        "max_position_error_m": _num(m["max_position_error_m"]),
    })
    if record["outcome"] == "finished" and result.passage_times_s:
        record["lap_time_s"] = _num(result.passage_times_s[-1])
    crash_t = sim.referee.crash_time_s
    if crash_t is not None:
        dt = sim.config.physics_dt_s
        i = int(np.clip(round(crash_t / dt), 0, sim.k * sim.n_inner))
        record["crash_position_m"] = [float(x) for x in sim.path[i]]
        record["crash_time_s"] = _num(crash_t)
    record["wall_time_s"] = time.perf_counter() - t0
    return record


# --- running many ----------------------------------------------------------------------------

_WORKER_LIMITED = False


def _init_worker() -> None:
    """A pool worker's set-up: one BLAS / OpenMP thread (the matrices are tiny; see
    :mod:`trackdesigner._blas`)."""
    global _WORKER_LIMITED
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    if not _WORKER_LIMITED:
        from trackdesigner._blas import limit_blas_threads

        limit_blas_threads()
        _WORKER_LIMITED = True


def run_one_in_worker(spec: SweepSpec, index: int) -> dict[str, Any]:
    """:func:`run_one` in a Ray worker, its BLAS limited first (once per worker)."""
    _init_worker()
    return run_one(spec, index)


@dataclass(frozen=True, eq=False)
class SweepResult:
    """A finished sweep: every run's record (by index), the :func:`summarize` summary, how
    long it took (s, wall clock), the backend and the workers used (processes, at most one
    per run; for Ray the CPUs asked of a local Ray)."""

    runs: tuple[dict[str, Any], ...]
    summary: dict[str, Any]
    wall_time_s: float
    backend: str
    workers: int


def _percentile(values: Sequence[float], q: float) -> float:
    return float(np.percentile(np.asarray(values, dtype=float), q))


def summarize(runs: Sequence[dict[str, Any]], wall_time_s: float) -> dict[str, Any]:
    """The sweep's summary: ``runs``, ``success_rate`` (finished / runs), ``lap_time_s``
    ``{mean, p50, p90}`` over the finished runs (None when none finished; percentiles
    interpolated linearly), ``crash_reasons`` (how many runs ended each way other than
    finishing: a crash by its reason, ``gate_frame``, ``ground``, ``out_of_bounds``,
    ``obstacle``, else by outcome, ``missed_gate``, ``time_limit``, ``plan_failed``; only
    the ways that occurred), ``outcomes`` (the count of every outcome), ``wall_time_s``
    and ``runs_per_s``."""
    n = len(runs)
    outcomes = dict.fromkeys(OUTCOMES, 0)
    reasons: dict[str, int] = {}
    laps: list[float] = []
    for r in runs:
        outcome = str(r["outcome"])
        outcomes[outcome] = outcomes.get(outcome, 0) + 1
        if outcome == "finished":
            if r.get("lap_time_s") is not None:
                laps.append(float(r["lap_time_s"]))
            continue
        key = str(r.get("crash_reason") or "unknown") if outcome == "crashed" else outcome
        reasons[key] = reasons.get(key, 0) + 1
    lap: dict[str, float | None] = {"mean": None, "p50": None, "p90": None}
    if laps:
        lap = {"mean": float(np.mean(laps)), "p50": _percentile(laps, 50),
               "p90": _percentile(laps, 90)}
    wall = float(wall_time_s)
    return {"runs": n, "success_rate": outcomes["finished"] / n if n else None,
            "lap_time_s": lap, "crash_reasons": dict(sorted(reasons.items())),
            "outcomes": outcomes, "wall_time_s": wall,
            "runs_per_s": n / wall if wall > 0 else None}


def require_ray() -> Any:
    """The ``ray`` module; InvalidOptionError naming the extra to install without it."""
    import importlib

    try:  # by name: mypy need not find the optional package
        ray = importlib.import_module("ray")
    except ImportError:
        raise InvalidOptionError(f"--backend ray needs Ray, an optional extra: "
                                 f"{RAY_INSTALL_HINT}") from None
    return ray


def run_sweep(spec: SweepSpec, *, workers: int | None = None, backend: str = "process",
              ray_address: str | None = None, progress: Progress | None = None) -> SweepResult:
    """Every run of ``spec``, sorted by index, and their summary.

    ``backend="process"``: ``workers`` processes on this machine (default ``os.cpu_count()``,
    never more than the runs; 1: in this process, one run after the other; the records are
    the same either way). ``backend="ray"``: Ray tasks, on the cluster at ``ray_address``
    (None: a local Ray with ``workers`` CPUs, started here and shut down after; an already
    initialised Ray is used as it is). ``progress(done, total)`` is called after each run;
    an exception it raises abandons the sweep (the runs not started are cancelled) and
    propagates. Raises InvalidOptionError for a bad backend, worker count or mass range,
    or a missing Ray.

    The pool's processes are started with "spawn" (they import ``__main__`` again): a script
    calling this needs the ``if __name__ == "__main__":`` guard, as any multiprocessing."""
    if backend not in BACKENDS:
        raise InvalidOptionError(f"--backend must be one of {', '.join(BACKENDS)}, "
                                 f"got {backend!r}")
    if workers is None:
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InvalidOptionError(f"--workers must be a positive integer, got {workers!r}")
    spec.check()
    ray = require_ray() if backend == "ray" else None
    t0 = time.perf_counter()
    if ray is not None:
        runs = _run_ray(ray, spec, workers, ray_address, progress)
    elif min(workers, spec.runs) == 1:
        runs = []
        for i in range(spec.runs):
            runs.append(run_one(spec, i))
            if progress is not None:
                progress(i + 1, spec.runs)
    else:
        runs = _run_pool(spec, min(workers, spec.runs), progress)
    wall = time.perf_counter() - t0
    runs.sort(key=lambda r: int(r["index"]))
    used = workers if ray is not None else min(workers, spec.runs)
    return SweepResult(tuple(runs), summarize(runs, wall), wall, backend, used)


def _run_pool(spec: SweepSpec, workers: int, progress: Progress | None
              ) -> list[dict[str, Any]]:
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait

    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context,
                               initializer=_init_worker)
    runs: list[dict[str, Any]] = []
    try:
        # At most two runs queued per worker: an abandoned sweep leaves little to cancel.
        pending: set[Future[dict[str, Any]]] = set()
        nxt = 0
        while nxt < spec.runs or pending:
            while nxt < spec.runs and len(pending) < 2 * workers:
                pending.add(pool.submit(run_one, spec, nxt))
                nxt += 1
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                runs.append(f.result())
                if progress is not None:
                    progress(len(runs), spec.runs)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return runs


def _run_ray(ray: Any, spec: SweepSpec, workers: int, address: str | None,
             progress: Progress | None) -> list[dict[str, Any]]:
    started = not ray.is_initialized()
    if started:
        options: dict[str, Any] = {"address": address, "ignore_reinit_error": True,
                                   "include_dashboard": False, "log_to_driver": False,
                                   "logging_level": logging.WARNING}
        if address is None:
            options["num_cpus"] = workers
        try:
            ray.init(**options)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            raise InvalidOptionError(f"--ray-address {address}: cannot connect to Ray "
                                     f"({exc})") from None
    runs: list[dict[str, Any]] = []
    pending: list[Any] = []
    try:
        task = ray.remote(run_one_in_worker)
        spec_ref = ray.put(spec)
        pending = [task.remote(spec_ref, i) for i in range(spec.runs)]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                runs.append(ray.get(ref))
                if progress is not None:
                    progress(len(runs), spec.runs)
    finally:
        for ref in pending:
            ray.cancel(ref)
        if started:
            ray.shutdown()
    return runs
