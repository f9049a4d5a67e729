"""The ``trackdesigner`` command line: ``solve`` (more subcommands come with later issues)."""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from . import __version__
from .core.errors import TrackDesignerError
from .core.feasibility import check_feasibility
from .core.mpc import MPCConfig
from .core.plan import DEFAULT_SPEED_MPS, PlanResult, TimingSpec, plan_trajectory
from .core.planner import SUPPORTED_DEGREES, MinSnapPlanner, PlannerOptions
from .core.track import Track
from .core.trajectory import DERIVATIVE_NAMES
from .summary import plan_summary

EXIT_OK, EXIT_ERROR, EXIT_USAGE = 0, 1, 2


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


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be positive and finite, got {text}")
    return v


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
    t.add_argument("--speed", type=_positive, default=DEFAULT_SPEED_MPS, metavar="MPS",
                   help="constant speed along the straight lines between gates (paper); with "
                        "--optimize-time alone: the target mean speed (default %(default)s)")
    t.add_argument("--optimize-time", action="store_true",
                   help="optimise segment durations: cost + alpha * total time (paper eq. 13)")
    knob = t.add_mutually_exclusive_group()
    knob.add_argument("--alpha", type=_positive, metavar="A",
                      help="time weight for --optimize-time (cost units per second)")
    knob.add_argument("--lap-time", type=_positive, metavar="S",
                      help="target total time for --optimize-time, seconds")
    q = p.add_argument_group("planner")
    q.add_argument("--degree", type=int, choices=SUPPORTED_DEGREES, default=5,
                   help="polynomial degree per segment (default %(default)s, the paper's)")
    q.add_argument("--minimize", type=_derivative, default="snap",
                   metavar="{acceleration,jerk,snap}",
                   help="derivative whose squared integral is minimised (default snap)")
    q.add_argument("--continuity", type=_derivative, default="acceleration",
                   metavar="{velocity,acceleration,jerk,snap}",
                   help="highest derivative continuous at junctions (default acceleration; "
                        "up to (degree-1)/2)")
    q.add_argument("--within-opening", action="store_true",
                   help="pass anywhere in the central part of each gate's opening, not its centre")
    q.add_argument("--opening-fraction", type=float, default=0.5, metavar="F",
                   help="usable fraction of width and height with --within-opening "
                        "(default %(default)s)")
    q.add_argument("--min-gate-speed", type=_positive, default=0.1, metavar="MPS",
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
    from .builtin import default_track
    from .files import load_track

    if args.track is None:
        return default_track()
    return load_track(args.track, gate_library=args.gate_library)


def planner_options(args: argparse.Namespace) -> PlannerOptions:
    return PlannerOptions(degree=args.degree, minimize=args.minimize, continuity=args.continuity,
                          within_opening=args.within_opening,
                          opening_fraction=args.opening_fraction,
                          min_gate_speed_mps=args.min_gate_speed, yaw=args.yaw)


def timing_spec(args: argparse.Namespace) -> TimingSpec:
    return TimingSpec(speed_mps=args.speed, optimize=args.optimize_time, alpha=args.alpha,
                      lap_time_s=args.lap_time)


def _print_summary(s: dict[str, Any]) -> None:
    feas = {True: "yes", False: "NO", None: "not checked"}[s["feasible"]]
    lines = [
        f"track          {s['track']}: {s['gates']} gates, {s['passages']} passages, "
        f"{s['segments']} segments",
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
    from .files import save_trajectory
    from .vehicle_files import load_vehicle

    track = load_track_argument(args)
    options = planner_options(args)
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
    from .core.lqr import LQRController
    from .core.mpc import MPCController

    comp = (not args.no_drag_compensation) if drag_compensation is None else drag_compensation
    if name == "lqr":
        return LQRController(vehicle, args.rate or 50.0, drag_compensation=comp)
    if name == "mpc":
        if args.paper:
            cfg = MPCConfig(horizon=10, rate_hz=20.0, drag_compensation=comp)
        else:
            cfg = MPCConfig(horizon=args.horizon, rate_hz=args.rate or MPCConfig.rate_hz,
                            drag_compensation=comp)
        return MPCController(vehicle, cfg)
    raise SystemExit(f"error: unknown controller {name!r}")


def add_disturbance_arguments(f: argparse._ArgumentGroup) -> None:
    """Wind, noise, seed, time limit and the gate frame: shared by simulate and experiment."""
    f.add_argument("--wind", default="0,0,0", metavar="VX,VY,VZ[,GUST_STD[,TAU]]",
                   help="mean wind (m/s, world) and optional gusts: standard deviation (m/s) "
                        "and time constant (s) (default %(default)s)")
    f.add_argument("--noise", default="0", metavar="POS[,VEL[,YAW]]",
                   help="standard deviation of the noise on the state the controller sees: "
                        "position m, velocity m/s, yaw rad (default %(default)s)")
    f.add_argument("--seed", type=int, default=0, metavar="N",
                   help="seed of every random draw (wind gusts, noise) (default %(default)s)")
    f.add_argument("--duration", type=_positive, metavar="S",
                   help="time limit (default: the trajectory's duration + 5 s)")
    f.add_argument("--frame-border", type=_positive, default=0.1, metavar="M",
                   help="width of each gate's frame around its opening; touching it is a "
                        "crash (default %(default)s)")


def add_flight_arguments(f: argparse._ArgumentGroup) -> None:
    """Controller settings shared by simulate and experiment."""
    f.add_argument("--rate", type=_positive, metavar="HZ",
                   help=f"outer-loop rate (default: LQR 50, MPC {MPCConfig.rate_hz:g})")
    f.add_argument("--horizon", type=_count, default=MPCConfig.horizon, metavar="N",
                   help="MPC prediction steps (default %(default)s)")
    f.add_argument("--paper", action="store_true",
                   help="the paper's MPC set-up: N = 10 at 20 Hz (weights are the paper's "
                        "by default)")
    f.add_argument("--no-drag-compensation", action="store_true",
                   help="do not add the known drag at the reference velocity (paper set-up)")


def cmd_simulate(args: argparse.Namespace) -> int:
    from .core.sim import Simulation
    from .files import save_trajectory
    from .flightlog import write_flight_csv, write_flight_png

    track, vehicle, config, plan = flight_setup(args)
    controller = build_controller(args.controller, vehicle, args)
    sim = Simulation(track, plan.trajectory, vehicle, controller, config,  # type: ignore[arg-type]
                     np.random.default_rng(args.seed))
    result = _run_with_progress(sim, show=not args.json and sys.stderr.isatty())
    metrics = dict(result.metrics)
    if args.out:
        from pathlib import Path

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        write_flight_csv(out / "flight.csv", result)
        title = (f"{track.name}: {controller.name.upper()}, "  # type: ignore[attr-defined]
                 f"{metrics['gates_passed']}/{metrics['gates_total']} gates, "
                 f"RMSE {metrics['rmse_position_m']:.3f} m")
        write_flight_png(out / "flight.png", result, track, title)
        save_trajectory(out / "trajectory.json", plan.trajectory)
        from .files import atomic_write_text

        atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
        metrics["out"] = str(out)
    if args.json:
        print(json.dumps(metrics))
    else:
        _print_flight(metrics)
    return EXIT_OK


def _run_with_progress(sim: Any, show: bool) -> Any:
    if not show:
        return sim.run()
    from tqdm import tqdm

    with tqdm(total=100, unit="%", desc="simulating", leave=False) as bar:
        def progress(fraction: float) -> None:
            bar.update(int(fraction * 100) - bar.n)
        return sim.run(progress)


def _print_flight(m: dict[str, Any]) -> None:
    status = ("finished" if m["completed"] else
              f"CRASHED ({m['crash_reason']})" if m["crashed"] else "time limit")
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
    from .core.disturbances import parse_noise, parse_wind
    from .core.race import RaceConfig
    from .core.sim import SimConfig

    return SimConfig(duration_s=args.duration, wind=parse_wind(args.wind),
                     noise=parse_noise(args.noise),
                     race=RaceConfig(frame_border_m=args.frame_border,
                                     drone_radius_m=2.0 * vehicle.arm_length_m))


def flight_setup(args: argparse.Namespace) -> tuple[Track, Any, Any, PlanResult]:
    """Track, vehicle, simulation settings and the planned trajectory of simulate/experiment."""
    from .vehicle_files import load_vehicle

    track = load_track_argument(args)
    vehicle = load_vehicle(args.vehicle)
    plan = plan_trajectory(track, planner_options(args), timing_spec(args),
                           limits=vehicle.limits, make_feasible=args.feasible)
    return track, vehicle, sim_config(args, vehicle), plan


def cmd_experiment(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .experiment import run_experiment, write_report
    from .files import save_trajectory

    track, vehicle, config, plan = flight_setup(args)
    runs = run_experiment(track, plan.trajectory, vehicle,
                          lambda name, comp: build_controller(name, vehicle, args, comp),
                          config, args.seed)
    out = Path(args.out)
    mpc = build_controller("mpc", vehicle, args, True)
    settings = {"track": track.name, "vehicle": vehicle.name,
                "timing": ("optimised" if args.optimize_time else "constant speed")
                + f" {args.speed:g} m/s", "lap_s": round(plan.trajectory.duration_s, 3),
                "LQR": f"{args.rate or 50.0:g} Hz", "MPC": f"N = {mpc.horizon_steps} at "
                f"{1.0 / mpc.dt_s:g} Hz", "wind": args.wind, "noise": args.noise,
                "seed": args.seed}
    doc = write_report(out, f"LQR against MPC on {track.name}", settings, runs,
                       plan.trajectory, track)
    save_trajectory(out / "trajectory.json", plan.trajectory)
    if args.json:
        print(json.dumps(doc))
    else:
        for line in doc["findings"]["text"]:
            print(line)
        print(f"wrote {out}/report.md, report.html, metrics.json and the figures")
    return EXIT_OK


def cmd_serve(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .server.serve import serve_designer, serve_headless

    data_dir = Path(args.data_dir) if args.data_dir else None
    if args.headless:
        if args.track:
            print("error: --headless serves the stored tracks and the built-in one; give "
                  "TRACK to the designer (without --headless)", file=sys.stderr)
            return EXIT_USAGE
        return serve_headless(args.host, args.api_port, data_dir)
    track = load_track_argument(args) if args.track else None
    return serve_designer(track, args.host, args.port, args.api_port, data_dir)


def cmd_convert(args: argparse.Namespace) -> int:
    from .files import save_track

    track = load_track_argument(args)
    save_track(args.out, track)
    print(f"wrote {args.out}: {track.name}, {len(track.gates)} gates"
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
    p.set_defaults(func=cmd_solve)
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
    m.set_defaults(func=cmd_simulate)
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
    e.set_defaults(func=cmd_experiment)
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
    v.set_defaults(func=cmd_serve)
    c = sub.add_parser(
        "convert", help="convert a track (FlightGoggles .yaml, lsy .toml, .json) to track JSON",
        description="Read TRACK in any supported format and write it as trackdesigner/track@1 "
                    "JSON. Example: trackdesigner convert challenge_hard.yaml hard.json")
    add_track_arguments(c)
    c.add_argument("out", metavar="OUT.json", help="where to write the track JSON (atomically)")
    c.set_defaults(func=cmd_convert)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "optimize_time", True) is False and (args.alpha or args.lap_time):
        parser.error("--alpha and --lap-time need --optimize-time")
    limit_blas_threads()
    try:
        return int(args.func(args))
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
