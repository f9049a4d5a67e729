"""The ``trackdesigner`` command line: ``solve``, ``simulate``, ``experiment``, ``serve``,
``convert``.

Every option is checked before any work starts; a bad one ends with exit code 2 and a message
naming the option (or file) and the reason. Exit codes: 0 done; 1 a failure of the machine
(a write that failed half-way, e.g. a full disk); 2 bad input; 3 the simulated flight crashed
or missed a gate (``simulate``, ``experiment``; the JSON is still printed).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from trackdesigner import __version__
from trackdesigner.core.control.lqr import LQR_RATE_HZ
from trackdesigner.core.control.mpc import MPCConfig
from trackdesigner.core.errors import InvalidOptionError, TrackDesignerError
from trackdesigner.core.geometry.polynomial import hermite_order
from trackdesigner.core.planning.minsnap import SUPPORTED_DEGREES, MinSnapPlanner, PlannerOptions
from trackdesigner.core.planning.pipeline import (
    DEFAULT_SPEED_MPS,
    PlanResult,
    TimingSpec,
    plan_trajectory,
)
from trackdesigner.core.planning.trajectory import ACCELERATION, DERIVATIVE_NAMES, SNAP
from trackdesigner.core.track.model import Track

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_FLIGHT_FAILED = 0, 1, 2, 3
MAX_SEED = 2**32 - 1  # as the REST API's
MAX_SPEED_MPS = 1000.0
MAX_LAP_TIME_S = 1.0e6
MAX_ALPHA = 1.0e12
MAX_DURATION_S = 3600.0  # an hour of flight logged at 1 kHz is ~0.6 GB
MAX_HORIZON = 200  # MPCConfig's limit
FAILED_OUTCOMES = ("crashed", "missed_gate")  # simulate's "outcome" that exits 3


class UsageError(Exception):
    """A bad option or path found before any work started: exit 2 with the message."""


def limit_blas_threads() -> None:
    """One BLAS thread: every matrix here is small, and OpenBLAS's spinning threads made the
    banded solves 100x slower on a busy 2-core machine."""
    import scipy.linalg  # noqa: F401  (loads SciPy's own OpenBLAS so the limit reaches it)
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)


def _derivative(name: str) -> int:
    if name.isdigit():
        return int(name)
    if name not in DERIVATIVE_NAMES:
        raise argparse.ArgumentTypeError(f"expected one of {', '.join(DERIVATIVE_NAMES)}")
    return DERIVATIVE_NAMES[name]


def _positive_up_to(high: float) -> Callable[[str], float]:
    """An argparse type: a finite number in (0, high]."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (np.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"must be positive and finite, got {text}")
        if v > high:
            raise argparse.ArgumentTypeError(f"must be at most {high:g}, got {text}")
        return v

    return parse


_positive = _positive_up_to(1.0e12)


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return v


def _option_text(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """An argparse type from a core parser that raises InvalidOptionError."""

    def wrapped(text: str) -> Any:
        try:
            return parse(text)
        except InvalidOptionError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    wrapped.__name__ = parse.__name__
    return wrapped


def _int_in(low: int, high: int) -> Callable[[str], int]:
    """An argparse type: an integer in [low, high]."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if not low <= v <= high:
            raise argparse.ArgumentTypeError(f"must be {low}-{high}, got {v}")
        return v

    return parse


_count = _int_in(1, 100_000)
_port = _int_in(0, 65535)
_seed = _int_in(0, MAX_SEED)


def check_output_file(option: str, path: str, suffixes: Sequence[str]) -> None:
    """Refuse, before any work, an output file that cannot be written: a directory, a missing
    or non-directory parent, an unwritable folder or an unsupported suffix."""
    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{option} {path}: is a directory; give a file name such as "
                         f"{p / ('out' + suffixes[0])}")
    if p.suffix.lower() not in suffixes:
        raise UsageError(f"{option} {path}: unsupported suffix {p.suffix or '(none)'!r}; "
                         f"accepted are {', '.join(suffixes)}")
    parent = p.parent
    if not parent.exists():
        raise UsageError(f"{option} {path}: the directory {parent} does not exist")
    if not parent.is_dir():
        raise UsageError(f"{option} {path}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {path}: cannot write in the directory {parent}")
    if p.exists() and not os.access(p, os.W_OK):
        raise UsageError(f"{option} {path}: the file is not writable")


def check_output_dir(option: str, path: str) -> None:
    """Refuse, before any work, an output folder that cannot be made or written."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{option} {path}: is a file, not a directory")
    existing = p
    while not existing.exists():  # the deepest ancestor that exists must be a writable folder
        existing = existing.parent
    if not existing.is_dir():
        raise UsageError(f"{option} {path}: {existing} is a file, not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {path}: cannot write in the directory {existing}")


def add_track_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("track", nargs="?", metavar="TRACK",
                   help="track file: .json (trackdesigner/track@1), FlightGoggles .yaml or "
                        "lsy_drone_racing .toml; default: the built-in 15-gate track")
    p.add_argument("--gate-library", metavar="FILE",
                   help="FlightGoggles gate library (default: nominal_gate_locations.yaml "
                        "beside the challenge file)")


def add_planner_arguments(p: argparse.ArgumentParser) -> None:
    """Timing and planner options, shared by solve, simulate and experiment."""
    t = p.add_argument_group("timing")
    t.add_argument("--speed", type=_positive_up_to(MAX_SPEED_MPS), default=DEFAULT_SPEED_MPS,
                   metavar="MPS",
                   help="constant speed along the straight lines between gates (paper); with "
                        "--optimize-time alone: the target mean speed (default %(default)s)")
    t.add_argument("--optimize-time", action="store_true",
                   help="optimise segment durations: cost + alpha * total time (paper eq. 13)")
    knob = t.add_mutually_exclusive_group()
    knob.add_argument("--alpha", type=_positive_up_to(MAX_ALPHA), metavar="A",
                      help="time weight for --optimize-time (cost units per second)")
    knob.add_argument("--lap-time", type=_positive_up_to(MAX_LAP_TIME_S), metavar="S",
                      help="target total time for --optimize-time, seconds")
    q = p.add_argument_group("planner")
    q.add_argument("--degree", type=int, choices=SUPPORTED_DEGREES, default=5,
                   help="polynomial degree per segment (default %(default)s, the paper's)")
    q.add_argument("--minimize", type=_derivative, metavar="{acceleration,jerk,snap}",
                   help="derivative whose squared integral is minimised (default snap, or "
                        "the highest the degree has: acceleration for degree 3)")
    q.add_argument("--continuity", type=_derivative,
                   metavar="{velocity,acceleration,jerk,snap}",
                   help="highest derivative continuous at junctions (default acceleration, "
                        "or the highest the degree allows, (degree-1)/2: velocity for "
                        "degree 3)")
    q.add_argument("--within-opening", action="store_true",
                   help="pass anywhere in the central part of each gate's opening, not its centre")
    q.add_argument("--opening-fraction", type=_fraction, default=0.5, metavar="F",
                   help="usable fraction of width and height with --within-opening "
                        "(default %(default)s)")
    q.add_argument("--min-gate-speed", type=_positive_up_to(MAX_SPEED_MPS), default=0.1,
                   metavar="MPS",
                   help="minimum speed along each gate's axis (default %(default)s)")
    q.add_argument("--yaw", choices=("forward", "zero"), default="forward",
                   help="forward: psi = atan2(vy, vx); zero: psi = 0 (the paper) (default forward)")
    v = p.add_argument_group("vehicle")
    v.add_argument("--vehicle", default="racer", metavar="NAME|FILE",
                   help="vehicle preset (racer, crazyflie) or a vehicle .json file "
                        "(default %(default)s)")
    v.add_argument("--feasible", action="store_true",
                   help="stretch the timing until the trajectory meets the vehicle's limits")


def load_track_argument(args: argparse.Namespace) -> Track:
    from trackdesigner.io.builtin import default_track
    from trackdesigner.io.files import load_track

    if args.gate_library is not None and (
            args.track is None or Path(args.track).suffix.lower() not in (".yaml", ".yml")):
        raise UsageError("--gate-library is for a FlightGoggles challenge (.yaml) TRACK")
    if args.track is None:
        return default_track()
    return load_track(args.track, gate_library=args.gate_library)


_NAMES = {v: k for k, v in DERIVATIVE_NAMES.items()}


def planner_options(args: argparse.Namespace) -> PlannerOptions:
    """The planner options; an unset --minimize / --continuity takes the highest derivative the
    degree allows up to snap / acceleration, an impossible one is refused naming the option."""
    degree, k = args.degree, hermite_order(args.degree)
    minimize = min(SNAP, degree - 1) if args.minimize is None else args.minimize
    if not 1 <= minimize < degree:
        raise UsageError(f"--minimize {_NAMES.get(minimize, minimize)}: degree {degree} "
                         f"polynomials can minimise at most {_NAMES[degree - 1]} (pass "
                         f"--minimize {_NAMES[degree - 1]}, or a higher --degree)")
    continuity = min(ACCELERATION, k) if args.continuity is None else args.continuity
    if not 1 <= continuity <= k:
        raise UsageError(f"--continuity {_NAMES.get(continuity, continuity)}: degree {degree} "
                         f"keeps at most the {_NAMES[k]} continuous (pass --continuity "
                         f"{_NAMES[k]}, or a higher --degree)")
    return PlannerOptions(degree=degree, minimize=minimize, continuity=continuity,
                          within_opening=args.within_opening,
                          opening_fraction=args.opening_fraction,
                          min_gate_speed_mps=args.min_gate_speed, yaw=args.yaw)


def timing_spec(args: argparse.Namespace) -> TimingSpec:
    return TimingSpec(speed_mps=args.speed, optimize=args.optimize_time, alpha=args.alpha,
                      lap_time_s=args.lap_time)


def plural(n: int, word: str) -> str:
    """``"1 gate"``, ``"2 gates"``."""
    return f"{n} {word}" + ("" if n == 1 else "s")


def _print_summary(s: dict[str, Any]) -> None:
    feas = {True: "yes", False: "NO", None: "not checked"}[s["feasible"]]
    lines = [
        f"track          {s['track']}: {plural(s['gates'], 'gate')}, "
        f"{plural(s['passages'], 'passage')}, {plural(s['segments'], 'segment')}",
        f"lap time       {s['lap_time_s']:.3f} s over {s['path_length_m']:.1f} m "
        f"(mean {s['mean_speed_mps']:.2f} m/s)",
        f"max speed      {s['max_speed_mps']:.2f} m/s",
        f"max accel      {s['max_accel_mps2']:.2f} m/s^2",
        f"cost           {s['cost']:.6g} ({s['method']})",
        f"solve          {s['solve_ms']:.3f} ms",
        f"feasible       {feas}" + (f" (timing stretched x{s['stretch']:.3f})"
                                    if s["stretch"] != 1.0 else ""),
    ]
    if "timing" in s:
        tm = s["timing"]
        lines.append(f"time optimiser {tm['iterations']} iterations, "
                     f"{'converged' if tm['converged'] else 'NOT converged'}: {tm['reason']}")
    for v in s["violations"][:20]:
        lines.append(f"  breaks {v['kind']:<9} t {v['t_start_s']:7.2f}-{v['t_end_s']:7.2f} s "
                     f"segment {v['segment']:3d}: {v['worst']:.3g} > {v['limit']:.3g} {v['units']}")
    if len(s["violations"]) > 20:
        lines.append(f"  ... and {len(s['violations']) - 20} more")
    if "out" in s:
        lines.append(f"wrote          {s['out']}")
    print("\n".join(lines))


def cmd_solve(args: argparse.Namespace) -> int:
    from trackdesigner.app.summary import plan_summary
    from trackdesigner.core.planning.feasibility import check_feasibility
    from trackdesigner.io.files import TRAJECTORY_SUFFIXES, save_trajectory
    from trackdesigner.io.vehicle_files import load_vehicle

    options = planner_options(args)
    if args.out:
        check_output_file("--out", args.out, TRAJECTORY_SUFFIXES)
        if Path(args.out).suffix.lower() == ".csv" and options.degree > 7:
            raise UsageError(f"--out {args.out}: the Crazyflie CSV holds degree 7 at most, "
                             f"not --degree {options.degree} (plan with --degree 7 or "
                             f"write .json)")
    track = load_track_argument(args)
    timing = timing_spec(args)
    limits = load_vehicle(args.vehicle).limits
    times, result = [], None
    for _ in range(args.repeat):
        # Timed: building and solving (and, with --feasible, the checks of the stretch loop).
        t0 = time.perf_counter()
        result = plan_trajectory(track, timing=timing, limits=limits if args.feasible else None,
                                 make_feasible=args.feasible, planner=MinSnapPlanner(options))
        times.append((time.perf_counter() - t0) * 1e3)
    assert result is not None
    if result.feasibility is None:
        result = replace(result, feasibility=check_feasibility(result.trajectory, limits))
    summary = plan_summary(track, result, statistics.median(times))
    if args.out:
        save_trajectory(args.out, result.trajectory)
        summary["out"] = str(args.out)
    if args.json:
        print(json.dumps(summary))
    else:
        _print_summary(summary)
    return EXIT_OK


def build_controller(name: str, vehicle: Any, args: argparse.Namespace,
                     drag_compensation: bool | None = None) -> Any:
    """The outer controller named on the command line (``drag_compensation`` overrides
    ``--no-drag-compensation``)."""
    comp = (not args.no_drag_compensation) if drag_compensation is None else drag_compensation
    if name == "lqr":
        from trackdesigner.core.control.lqr import LQRController

        return LQRController(vehicle, args.rate or LQR_RATE_HZ, drag_compensation=comp)
    if name == "mpc":
        from trackdesigner.core.control.mpc import MPCController

        if args.paper:
            cfg = MPCConfig(horizon=10, rate_hz=20.0, drag_compensation=comp)
        else:
            cfg = MPCConfig(horizon=args.horizon, rate_hz=args.rate or MPCConfig.rate_hz,
                            drag_compensation=comp)
        return MPCController(vehicle, cfg)
    raise UsageError(f"unknown controller {name!r}")


def _wind(text: str) -> str:
    """``--wind``, checked now (the text is kept for reports and parsed again when flying)."""
    from trackdesigner.core.sim.disturbances import parse_wind

    _option_text(parse_wind)(text)
    return text


def _noise(text: str) -> str:
    from trackdesigner.core.sim.disturbances import parse_noise

    _option_text(parse_noise)(text)
    return text


def add_disturbance_arguments(f: argparse._ArgumentGroup) -> None:
    """Wind, noise, seed, time limit and the gate frame: shared by simulate and experiment."""
    f.add_argument("--wind", type=_wind, default="0,0,0", metavar="VX,VY,VZ[,GUST_STD[,TAU]]",
                   help="mean wind (m/s, world) and optional gusts: standard deviation (m/s) "
                        "and time constant (s) (default %(default)s)")
    f.add_argument("--noise", type=_noise, default="0", metavar="POS[,VEL[,YAW]]",
                   help="standard deviation of the noise on the state the controller sees: "
                        "position m, velocity m/s, yaw rad (default %(default)s)")
    f.add_argument("--seed", type=_seed, default=0, metavar="N",
                   help=f"seed of every random draw (wind gusts, noise), 0-{MAX_SEED} "
                        "(default %(default)s)")
    f.add_argument("--duration", type=_positive_up_to(MAX_DURATION_S), metavar="S",
                   help="time limit (default: the trajectory's duration + 5 s)")
    f.add_argument("--frame-border", type=_positive_up_to(100.0), default=0.1, metavar="M",
                   help="width of each gate's frame around its opening; touching it is a "
                        "crash (default %(default)s)")


def add_flight_arguments(f: argparse._ArgumentGroup) -> None:
    """Controller settings shared by simulate and experiment."""
    f.add_argument("--rate", type=_rate, metavar="HZ",
                   help=f"outer-loop rate, 1-1000 Hz (default: LQR {LQR_RATE_HZ:g}, "
                        f"MPC {MPCConfig.rate_hz:g})")
    f.add_argument("--horizon", type=_int_in(1, MAX_HORIZON), default=MPCConfig.horizon,
                   metavar="N", help=f"MPC prediction steps, 1-{MAX_HORIZON} "
                                     "(default %(default)s)")
    f.add_argument("--paper", action="store_true",
                   help="the paper's MPC set-up: N = 10 at 20 Hz (weights are the paper's "
                        "by default)")
    f.add_argument("--no-drag-compensation", action="store_true",
                   help="do not add the known drag at the reference velocity (paper set-up)")


def _rate(text: str) -> float:
    v = _positive_up_to(1000.0)(text)
    if v < 1.0:
        raise argparse.ArgumentTypeError(f"must be 1-1000 Hz, got {text}")
    return v


def cmd_simulate(args: argparse.Namespace) -> int:
    from trackdesigner.app.warmup import notice_if_compiling
    from trackdesigner.core.sim.simulation import Simulation
    from trackdesigner.io.files import atomic_write_text, save_trajectory
    from trackdesigner.io.flightlog import write_flight_csv, write_flight_png

    if args.out:
        check_output_dir("--out", args.out)
    track, vehicle, config, plan = flight_setup(args)
    controller = build_controller(args.controller, vehicle, args)
    sim = Simulation(track, plan.trajectory, vehicle, controller, config,
                     np.random.default_rng(args.seed))
    notice_if_compiling(quiet=args.json)
    result = _run_with_progress(sim, show=not args.json and sys.stderr.isatty())
    metrics = dict(result.metrics)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        write_flight_csv(out / "flight.csv", result)
        title = (f"{track.name}: {controller.name.upper()}, "
                 f"{metrics['gates_passed']}/{metrics['gates_total']} gates, "
                 f"RMSE {metrics['rmse_position_m']:.3f} m")
        write_flight_png(out / "flight.png", result, track, title)
        save_trajectory(out / "trajectory.json", plan.trajectory)
        atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
        metrics["out"] = str(out)
    if args.json:
        print(json.dumps(metrics))
    else:
        _print_flight(metrics)
    return EXIT_FLIGHT_FAILED if metrics["outcome"] in FAILED_OUTCOMES else EXIT_OK


def _run_with_progress(sim: Any, show: bool) -> Any:
    if not show:
        return sim.run()
    from tqdm import tqdm

    with tqdm(total=100, unit="%", desc="simulating", leave=False) as bar:
        def progress(fraction: float) -> None:
            bar.update(int(fraction * 100) - bar.n)
        return sim.run(progress)


def _print_flight(m: dict[str, Any]) -> None:
    status = {"finished": "finished", "crashed": f"CRASHED ({m['crash_reason']})",
              "missed_gate": "MISSED A GATE", "time_limit": "time limit"}[m["outcome"]]
    laps = ", ".join(f"{x:.2f}" for x in m["lap_times_s"]) or "-"
    print("\n".join([
        f"controller     {m['controller']}: {status}",
        f"gates          {m['gates_passed']}/{m['gates_total']}, lap times {laps} s",
        f"position error RMSE {m['rmse_position_m']:.3f} m, max {m['max_position_error_m']:.3f} m",
        f"velocity error RMSE {m['rmse_velocity_mps']:.3f} m/s",
        f"speed          mean {m['mean_speed_mps']:.2f} m/s, max {m['max_speed_mps']:.2f} m/s; "
        f"max tilt {m['max_tilt_deg']:.1f} deg",
        f"time           {m['sim_time_s']:.2f} s simulated in {m['wall_time_s']:.3f} s "
        f"({m['realtime_factor']:.0f}x real time)",
        f"controller     solve p50 {m['controller_solve_ms_p50']:.3f} ms, "
        f"p99 {m['controller_solve_ms_p99']:.3f} ms",
    ] + ([f"wrote          {m['out']}/flight.csv, flight.png, trajectory.json, metrics.json"]
         if "out" in m else [])))


def sim_config(args: argparse.Namespace, vehicle: Any) -> Any:
    from trackdesigner.core.sim.disturbances import parse_noise, parse_wind
    from trackdesigner.core.sim.referee import RaceConfig
    from trackdesigner.core.sim.simulation import SimConfig

    return SimConfig(duration_s=args.duration, wind=parse_wind(args.wind),
                     noise=parse_noise(args.noise),
                     race=RaceConfig(frame_border_m=args.frame_border,
                                     drone_radius_m=2.0 * vehicle.arm_length_m))


def flight_setup(args: argparse.Namespace) -> tuple[Track, Any, Any, PlanResult]:
    """Track, vehicle, simulation settings and the planned trajectory of simulate/experiment."""
    from trackdesigner.io.vehicle_files import load_vehicle

    options = planner_options(args)
    track = load_track_argument(args)
    vehicle = load_vehicle(args.vehicle)
    plan = plan_trajectory(track, options, timing_spec(args),
                           limits=vehicle.limits, make_feasible=args.feasible)
    from trackdesigner.core.sim.simulation import SimConfig

    flight_s = plan.trajectory.duration_s + SimConfig.extra_time_s
    if args.duration is None and flight_s > MAX_DURATION_S:
        raise UsageError(f"the trajectory lasts {plan.trajectory.duration_s:.0f} s; a flight "
                         f"is simulated for at most {MAX_DURATION_S:.0f} s (pass --duration "
                         f"S to fly part of it, or a higher --speed)")
    return track, vehicle, sim_config(args, vehicle), plan


def cmd_experiment(args: argparse.Namespace) -> int:
    from trackdesigner.app.experiment import run_experiment, write_report
    from trackdesigner.app.warmup import notice_if_compiling
    from trackdesigner.io.files import save_trajectory

    check_output_dir("--out", args.out)
    track, vehicle, config, plan = flight_setup(args)
    notice_if_compiling(quiet=args.json)
    runs = run_experiment(track, plan.trajectory, vehicle,
                          lambda name, comp: build_controller(name, vehicle, args, comp),
                          config, args.seed)
    out = Path(args.out)
    mpc = build_controller("mpc", vehicle, args, True)
    settings = {"track": track.name, "vehicle": vehicle.name,
                "timing": ("optimised" if args.optimize_time else "constant speed")
                + f" {args.speed:g} m/s", "lap_s": round(plan.trajectory.duration_s, 3),
                "LQR": f"{args.rate or LQR_RATE_HZ:g} Hz", "MPC": f"N = "
                f"{mpc.horizon_steps} at {1.0 / mpc.dt_s:g} Hz", "wind": args.wind,
                "noise": args.noise, "seed": args.seed}
    doc = write_report(out, f"LQR against MPC on {track.name}", settings, runs,
                       plan.trajectory, track)
    save_trajectory(out / "trajectory.json", plan.trajectory)
    failed = [r.key for r in runs if r.result.metrics["outcome"] in FAILED_OUTCOMES]
    if args.json:
        print(json.dumps(doc))
    else:
        for line in doc["findings"]["text"]:
            print(line)
        print(f"wrote {out}/report.md, report.html, metrics.json and the figures")
        if failed:
            print(f"failed flights (crashed or missed a gate): {', '.join(failed)}")
    return EXIT_FLIGHT_FAILED if failed else EXIT_OK


def check_host(host: str) -> None:
    """Refuse an address this machine cannot listen on (unknown name, not a local address)."""
    import socket

    try:
        infos = socket.getaddrinfo(host, 0, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise UsageError(f"--host {host}: not an address or a known host name "
                         f"({getattr(exc, 'strerror', None) or exc})") from None
    family, _, _, _, address = infos[0]
    try:
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.bind(address)
    except OSError as exc:
        raise UsageError(f"--host {host}: cannot listen there ({exc.strerror or exc})") from None


def cmd_serve(args: argparse.Namespace) -> int:
    from trackdesigner.server.serve import serve_designer, serve_headless

    check_host(args.host)
    if args.data_dir:
        check_output_dir("--data-dir", args.data_dir)
    data_dir = Path(args.data_dir) if args.data_dir else None
    if args.headless:
        if args.track:
            raise UsageError("--headless serves the stored tracks and the built-in one; give "
                             "TRACK to the designer (without --headless)")
        return serve_headless(args.host, args.api_port, data_dir)
    track = load_track_argument(args) if args.track else None
    return serve_designer(track, args.host, args.port, args.api_port, data_dir)


def cmd_convert(args: argparse.Namespace) -> int:
    from trackdesigner.io.files import save_track

    check_output_file("OUT", args.out, (".json",))
    track = load_track_argument(args)
    save_track(args.out, track)
    print(f"wrote {args.out}: {track.name}, {plural(len(track.gates), 'gate')}"
          + (f", {track.laps} laps" if track.laps > 1 else ""))
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="trackdesigner",
        description="Design drone-racing tracks, plan minimum-snap trajectories through the "
                    "gates, and fly them with LQR and MPC.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser(
        "solve", help="plan the minimum-snap trajectory through a track",
        description="Plan the minimum-snap trajectory through TRACK and print its summary. "
                    "Example: trackdesigner solve --optimize-time --speed 10 --out traj.csv")
    add_track_arguments(p)
    add_planner_arguments(p)
    o = p.add_argument_group("output")
    o.add_argument("--out", metavar="FILE",
                   help="write the trajectory: .json (trackdesigner/trajectory@1) or .csv "
                        "(Crazyflie/crazyswarm polynomial CSV, degree <= 7)")
    o.add_argument("--repeat", type=_count, default=1, metavar="N",
                   help="solve N times in process and report the median solve_ms")
    o.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_solve, parser=p)
    m = sub.add_parser(
        "simulate", help="fly a track's trajectory in the quadrotor simulator",
        description="Plan the trajectory through TRACK and fly it in the simulator (rigid body, "
                    "rotors with motor lag, drag, 1 kHz body-rate loop, attitude loop) with the "
                    "outer controller. Example: trackdesigner simulate --speed 6 --out run/")
    add_track_arguments(m)
    add_planner_arguments(m)
    f = m.add_argument_group("flight")
    f.add_argument("--controller", choices=("lqr", "mpc"), default="lqr",
                   help="outer controller on the flat model (default %(default)s)")
    add_flight_arguments(f)
    add_disturbance_arguments(f)
    o = m.add_argument_group("output")
    o.add_argument("--out", metavar="DIR",
                   help="write flight.csv (per physics step), flight.png, trajectory.json, "
                        "metrics.json")
    o.add_argument("--json", action="store_true", help="print one JSON object")
    m.set_defaults(func=cmd_simulate, parser=m)
    e = sub.add_parser(
        "experiment", help="LQR against MPC, with and without drag compensation: a report",
        description="Plan the trajectory through TRACK and fly it four times (LQR and MPC, "
                    "each with and without drag compensation) with the same vehicle, "
                    "disturbances and seed; write report.md, report.html, metrics.json and the "
                    "paper's figures into DIR. Example: trackdesigner experiment --speed 11 "
                    "--out exp/")
    add_track_arguments(e)
    add_planner_arguments(e)
    g = e.add_argument_group("flight")
    add_flight_arguments(g)
    add_disturbance_arguments(g)
    e.add_argument("--out", metavar="DIR", required=True, help="where to write the report")
    e.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    e.set_defaults(func=cmd_experiment, parser=e)
    v = sub.add_parser(
        "serve", help="run the 3D designer with the REST API (or --headless: the API alone)",
        description="Serve the 3D designer (viser, in the browser: drag a gate's gizmo and "
                    "the spline re-solves while the MPC keeps flying it) and the REST API "
                    "(OpenAPI at /docs) with the live flight streamed on /live/stream. Binds "
                    "127.0.0.1 by default; --host exposes it on purpose. Ctrl-C stops it.")
    add_track_arguments(v)
    v.add_argument("--headless", action="store_true",
                   help="without the 3D designer (for scripts and CI)")
    v.add_argument("--port", type=_port, default=8080, metavar="PORT",
                   help="3D designer port; viser moves to the next free one if it is taken "
                        "(default %(default)s)")
    v.add_argument("--host", default="127.0.0.1", help="address to bind (default %(default)s)")
    v.add_argument("--api-port", type=_port, default=8000, metavar="PORT",
                   help="REST API port; 0 picks a free one (default %(default)s)")
    v.add_argument("--data-dir", metavar="DIR",
                   help="where tracks are stored (default: the user's data directory)")
    v.set_defaults(func=cmd_serve, parser=v)
    c = sub.add_parser(
        "convert", help="convert a track (FlightGoggles .yaml, lsy .toml, .json) to track JSON",
        description="Read TRACK in any supported format and write it as trackdesigner/track@1 "
                    "JSON. Example: trackdesigner convert challenge_hard.yaml hard.json")
    add_track_arguments(c)
    c.add_argument("out", metavar="OUT.json", help="where to write the track JSON (atomically)")
    c.set_defaults(func=cmd_convert, parser=c)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    command = args.parser
    if getattr(args, "optimize_time", True) is False and (args.alpha or args.lap_time):
        command.error("--alpha and --lap-time need --optimize-time")
    limit_blas_threads()
    try:
        return int(args.func(args))
    except UsageError as exc:
        print(f"{command.prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{command.prog}: interrupted", file=sys.stderr)
        return 130
    except TrackDesignerError as exc:
        print(f"error: {exc}", file=sys.stderr)
        for note in getattr(exc, "__notes__", ()):
            print(f"  ({note})", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:  # the reader went away (e.g. `| head`): nothing to report
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_ERROR
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
