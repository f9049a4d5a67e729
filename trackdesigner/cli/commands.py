"""The commands (``cmd_*``: the parsed options in, the exit code out) and their printers.

A flight is set up as for the REST API and the designer: the options become a
:class:`~trackdesigner.app.flight.FlightSpec` (:func:`~.options.flight_spec`) and
:mod:`trackdesigner.app.flight` plans and builds it. The simulator is imported only by the
commands that fly.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from trackdesigner.cli.options import (
    EXIT_FLIGHT_FAILED,
    EXIT_OK,
    MAX_DURATION_S,
    UsageError,
    api_token,
    check_host,
    check_output_dir,
    check_output_file,
    flight_spec,
    limit_margin,
    load_track_argument,
    planning_spec,
    timing_mode,
)
from trackdesigner.cli.status import StatusLine, status_line
from trackdesigner.io.formats import finite_json

if TYPE_CHECKING:
    from trackdesigner.app.flight import FlightSpec, Plan
    from trackdesigner.app.warmup import StartUp
    from trackdesigner.core.planning.race import Progress
    from trackdesigner.core.planning.timing import Status
    from trackdesigner.core.sim.simulation import SimResult, Simulation

FAILED_OUTCOMES = ("crashed", "missed_gate")  # simulate's "outcome" that exits 3


def plural(n: int, word: str) -> str:
    """``"1 gate"``, ``"2 gates"``."""
    return f"{n} {word}" + ("" if n == 1 else "s")


# --- solve ------------------------------------------------------------------------------------

def cmd_solve(args: argparse.Namespace) -> int:
    from trackdesigner.app.flight import checked, clearance_for, plan_trajectory_for
    from trackdesigner.app.summary import plan_summary, unflyable_message
    from trackdesigner.core.planning.minsnap import MinSnapPlanner
    from trackdesigner.io.files import TRAJECTORY_SUFFIXES, save_trajectory
    from trackdesigner.io.vehicle_files import load_vehicle

    spec = planning_spec(args)
    if args.out:
        check_output_file("--out", args.out, TRAJECTORY_SUFFIXES)
        if Path(args.out).suffix.lower() == ".csv" and spec.planner.degree > 7:
            raise UsageError(f"--out {args.out}: the Crazyflie CSV holds degree 7 at most, "
                             f"not --degree {spec.planner.degree} (plan with --degree 7 or "
                             f"write .json)")
    track = load_track_argument(args)
    spec.timing()  # a bad combination is refused before the vehicle file is read
    vehicle = load_vehicle(args.vehicle)
    check_limit_margin(args, vehicle.limits)
    limits, clearance = vehicle.limits, clearance_for(vehicle)
    times, result = [], None
    for _ in range(args.repeat):
        # Timed: building and solving (and, with --feasible, the checks of the stretch loop).
        t0 = time.perf_counter()
        planner = MinSnapPlanner(spec.planner_options(limits))
        with planning_file(args), planning_status(spec, show=shows_status(args)) as (progress,
                                                                                status):
            result = plan_trajectory_for(track, spec, limits, planner=planner,
                                         check=False, clearance=clearance, progress=progress,
                                         status=status)
        times.append((time.perf_counter() - t0) * 1e3)
    assert result is not None
    result = checked(result, limits, track=track, clearance=clearance)
    summary = plan_summary(track, result, statistics.median(times))
    refused = unflyable_message(result, track)
    if args.out and refused is None:  # a path that hits something is not written
        save_trajectory(args.out, result.trajectory)
        summary["out"] = str(args.out)
    if args.json:
        print(json.dumps(finite_json(summary)))
    else:
        print_summary(summary)
    if refused is not None:
        not_written = f" ({args.out} not written)" if args.out else ""
        print(f"trackdesigner solve: {refused}{not_written}", file=sys.stderr)
        return EXIT_FLIGHT_FAILED
    return EXIT_OK


def check_limit_margin(args: argparse.Namespace, limits: Any) -> None:
    """Refuse a ``--limit-margin`` the vehicle cannot hover within, naming the flag (the
    planner's own message names its parameter)."""
    from trackdesigner.core.errors import InvalidOptionError
    from trackdesigner.core.planning.timing import margin_limits

    if not hasattr(args, "limit_margin") or timing_mode(args) not in ("limits", "race"):
        return
    margin = limit_margin(args)
    try:
        margin_limits(limits, margin)
    except InvalidOptionError as exc:
        raise UsageError(str(exc).replace("limit_margin", "--limit-margin")) from None


def print_summary(s: dict[str, Any]) -> None:
    feas = {True: "yes", False: "NO", None: "not checked"}[s["feasible"]]
    lines = [
        f"track          {s['track']}: {plural(s['gates'], 'gate')}, "
        f"{plural(s['passages'], 'passage')}, {plural(s['segments'], 'segment')}",
        f"lap time       {s['lap_time_s']:.3f} s to the last passage"
        + (f", {s['flight_time_s']:.3f} s with the braking to a hover"
           if s["flight_time_s"] > s["lap_time_s"] + 1e-9 else "")
        + f"; {s['path_length_m']:.1f} m (mean {s['mean_speed_mps']:.2f} m/s)",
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
    if "race" in s:
        r = s["race"]
        lines.append(f"race line      {r['pieces_per_segment']} pieces per segment, "
                     f"{r['iterations']} iterations in {r['rounds']} rounds, "
                     f"{r['touch_ups']} touch-ups"
                     + (f", rotors {100 * r['rotor_floor_fraction']:.0f}-"
                        f"{100 * r['rotor_peak_fraction']:.0f} % of max"
                        if r["rotor_peak_fraction"] is not None else "")
                     + (" (CANCELLED: the best line so far)" if r["cancelled"] else ""))
        if r.get("margins"):
            lines.append("race margins   " + _margins_line(r["margins"]))
    if "within_limits" in s:
        wl = s["within_limits"]
        how = (f"constant {wl['constant_speed_mps']:.2f} m/s kept" if wl["used_constant_speed"]
               else f"per segment; best constant speed {wl['constant_speed_mps']:.2f} m/s: "
                    f"{wl['constant_lap_time_s']:.3f} s")
        lines.append(f"timing         within {wl['margin']:.0%} of the limits, {how}")
        lines.append(f"               {wl['iterations']} rounds, "
                     f"{'converged' if wl['converged'] else 'NOT converged'}: {wl['reason']}")
    for v in s["violations"][:20]:
        if "description" in v:  # a geometric contact, in words
            lines.append(f"  {v['kind']:<9}      {v['description']}")
            continue
        lines.append(f"  breaks {v['kind']:<9} t {v['t_start_s']:7.2f}-{v['t_end_s']:7.2f} s "
                     f"segment {v['segment']:3d}: {v['worst']:.3g} > {v['limit']:.3g} {v['units']}")
    if len(s["violations"]) > 20:
        lines.append(f"  ... and {len(s['violations']) - 20} more")
    lines += warning_lines(s.get("warnings", ()))
    if "out" in s:
        lines.append(f"wrote          {s['out']}")
    print("\n".join(lines))


def warning_lines(warnings: Any) -> list[str]:
    """The printout's lines of a summary's ``warnings`` (none: no lines)."""
    return [f"warning        {w}" for w in warnings]


# --- simulate and experiment ------------------------------------------------------------------

def plan_from_arguments(args: argparse.Namespace, controller: str | None = None) -> Plan:
    """The planned flight of simulate / experiment (any length up to ``MAX_DURATION_S`` of
    simulated time; the trajectory is always checked against the vehicle's limits)."""
    from trackdesigner.app.flight import flight_duration_s, plan_flight
    from trackdesigner.io.vehicle_files import load_vehicle

    spec = flight_spec(args, controller)
    track = load_track_argument(args)
    vehicle = load_vehicle(args.vehicle)
    check_limit_margin(args, vehicle.limits)
    with (planning_file(args),
          planning_status(spec, show=shows_status(args)) as (progress, status)):
        plan = plan_flight(track, spec, max_flight_s=None, vehicle=vehicle, progress=progress,
                           status=status)
    if flight_duration_s(spec, plan.trajectory) > MAX_DURATION_S:  # only without --duration
        raise UsageError(f"the trajectory lasts {plan.trajectory.duration_s:.0f} s; a flight "
                         f"is simulated for at most {MAX_DURATION_S:.0f} s (pass --duration "
                         f"S to fly part of it, or a higher --speed)")
    refused = unflyable_plan(plan)
    if refused is not None:  # solve refuses this plan (exit 3); a flight shows what it hits
        prog = args.parser.prog if hasattr(args, "parser") else "trackdesigner"
        print(f"{prog}: warning: {refused}; flying it anyway (solve refuses it)",
              file=sys.stderr)
    return plan


def unflyable_plan(plan: Plan) -> str | None:
    """What ``solve`` says of ``plan`` when it refuses it as not flyable (the same words,
    :func:`~trackdesigner.app.summary.unflyable_message`), else None."""
    from trackdesigner.app.summary import unflyable_message

    return unflyable_message(plan, plan.track)


def simulate_controller(args: argparse.Namespace) -> str:
    """``simulate``'s outer controller: ``--controller``, else the MPC for a race line
    (``--race``, flown at ``RACE_MPC``) and the LQR for every other timing."""
    if args.controller is not None:
        return str(args.controller)
    return "mpc" if args.race else "lqr"


def cmd_simulate(args: argparse.Namespace) -> int:
    from trackdesigner.app.flight import new_simulation
    from trackdesigner.app.summary import flight_summary
    from trackdesigner.io.files import atomic_write_text, save_trajectory
    from trackdesigner.io.flightlog import write_flight_csv, write_flight_png

    if args.out:
        check_output_dir("--out", args.out)
    plan = plan_from_arguments(args, simulate_controller(args))
    start = start_up(plan, quiet=not shows_status(args))
    sim = new_simulation(plan)
    result = run_with_progress(sim, show=shows_status(args))
    metrics = flight_summary(result.metrics, plan.track)
    refused = unflyable_plan(plan)
    if refused is not None:
        metrics["warnings"] = [refused, *metrics["warnings"]]
    # the flight's wall time and real-time factor are the flight's alone (warm kernels)
    metrics["startup_s"] = start.startup_s
    metrics["compile_s"] = start.compile_s
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        write_flight_csv(out / "flight.csv", result)
        title = (f"{plan.track.name}: {sim.controller.name.upper()}, "
                 f"{metrics['gates_passed']}/{metrics['gates_total']} gates, "
                 f"RMSE {metrics['rmse_position_m']:.3f} m")
        write_flight_png(out / "flight.png", result, plan.track, title)
        save_trajectory(out / "trajectory.json", plan.trajectory)
        atomic_write_text(out / "metrics.json", json.dumps(finite_json(metrics), indent=2) + "\n")
        metrics["out"] = str(out)
    if args.json:
        print(json.dumps(finite_json(metrics)))
    else:
        print_flight(metrics)
    return EXIT_FLIGHT_FAILED if metrics["outcome"] in FAILED_OUTCOMES else EXIT_OK


@contextmanager
def planning_file(args: argparse.Namespace) -> Iterator[None]:
    """Name the track file (TRACK) in a note on a planning error raised inside (the planner
    names the passages and gates, not the file they came from)."""
    from trackdesigner.core.errors import PlanningError

    try:
        yield
    except PlanningError as exc:
        if getattr(args, "track", None):
            exc.add_note(f"while planning the track file {args.track}")
        raise


def shows_status(args: argparse.Namespace) -> bool:
    """Whether a command shows what it is doing on stderr: always, but with ``--json`` only
    on a terminal (a script reading the JSON gets a quiet stderr; a person at a terminal is
    never left waiting in silence)."""
    return not getattr(args, "json", False) or sys.stderr.isatty()


@contextmanager
def planning_status(spec: FlightSpec, show: bool
                    ) -> Iterator[tuple[Progress | None, Status | None]]:
    """The planning's progress on stderr (:mod:`.status`): the race line's callback (None
    unless a race line) and every other step's; (None, None) unless ``show``."""
    if not show:
        yield None, None
        return
    with StatusLine(first="planning") as line:
        yield (line.progress if spec.timing_mode == "race" else None), line


def start_up(plan: Plan, *, quiet: bool, log_flight: bool = True) -> StartUp:
    """:func:`~trackdesigner.app.warmup.warm_up` before the flight's clock starts, with the
    compile notice and the kernel being compiled on stderr (unless ``quiet``)."""
    from trackdesigner.app.warmup import notice_if_compiling, warm_up

    cold = notice_if_compiling(quiet=quiet)
    with status_line(not quiet, "compiling the simulator" if cold
                     else "loading the simulator") as line:
        return warm_up(plan, log_flight=log_flight,
                       on_compile=lambda name: line(f"compiling the simulator: {name}"))


def run_with_progress(sim: Simulation, show: bool) -> SimResult:
    """Fly ``sim`` to the end, with a progress bar on stderr if ``show`` (a tqdm bar on a
    terminal, a line every few seconds off one)."""
    if not show:
        return sim.run()
    if not sys.stderr.isatty():
        with StatusLine(first="simulating") as line:
            return sim.run(lambda fraction: line(f"simulating {100 * fraction:3.0f} %"))
    from tqdm import tqdm

    with tqdm(total=100, unit="%", desc="simulating", leave=False) as bar:
        def progress(fraction: float) -> None:
            bar.update(int(fraction * 100) - bar.n)
        return sim.run(progress)


def print_flight(m: dict[str, Any]) -> None:
    from trackdesigner.app.summary import crash_words

    crash = f"CRASHED: {crash_words(m.get('crash_reason'), m.get('crash_detail'))}"
    status = {"finished": "finished", "crashed": crash,
              "missed_gate": "MISSED A GATE", "time_limit": "time limit"}[m["outcome"]]
    laps = ", ".join(f"{x:.2f}" for x in m["lap_times_s"]) or "-"
    print("\n".join([
        f"controller     {m['controller']}: {status}",
        f"gates          {m['gates_passed']}/{m['gates_total']}, lap times {laps} s",
        f"position error RMSE {m['rmse_position_m']:.3f} m, max {m['max_position_error_m']:.3f} m",
        f"velocity error RMSE {m['rmse_velocity_mps']:.3f} m/s",
    ] + (["per lap        RMSE " + ", ".join("-" if x is None else f"{x:.4f}"
                                              for x in m["lap_rmse_position_m"]) + " m"]
         if len(m.get("lap_rmse_position_m", ())) > 1 else []) + [
        f"speed          mean {m['mean_speed_mps']:.2f} m/s, max {m['max_speed_mps']:.2f} m/s; "
        f"max tilt {m['max_tilt_deg']:.1f} deg"
        + (f" (limit {m['tilt_limit_deg']:g})" if m.get("tilt_limit_deg") is not None else ""),
    ] + ([f"rotors         saturated {100 * m['rotor_saturated_fraction']:.1f} % of the time, "
          f"longest {m['longest_rotor_saturation_s']:.3f} s"]
         if m.get("rotor_saturated_fraction") is not None else []) + [
        f"time           {m['sim_time_s']:.2f} s simulated in {m['wall_time_s']:.3f} s "
        f"({m['realtime_factor']:.0f}x real time)"
        + (f"; start-up before it {m['startup_s']:.2f} s"
           + (f", of which compiling the simulator {m['compile_s']:.1f} s (first run only)"
              if m.get("compile_s") else "")
           if "startup_s" in m else ""),
        f"controller     solve p50 {m['controller_solve_ms_p50']:.3f} ms, "
        f"p99 {m['controller_solve_ms_p99']:.3f} ms",
    ] + warning_lines(m.get("warnings", ())) + (
        [f"wrote          {m['out']}/flight.csv, flight.png, trajectory.json, metrics.json"]
        if "out" in m else [])))


def cmd_experiment(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from trackdesigner.app.experiment import run_experiment, write_report
    from trackdesigner.io.files import save_trajectory

    check_output_dir("--out", args.out)
    plan = plan_from_arguments(args)
    spec, track, traj = plan.spec, plan.track, plan.trajectory
    for controller in ("lqr", "mpc"):  # the compile is in neither flight's solve times
        start_up(replace(plan, spec=replace(spec, controller=controller)),
                 quiet=not shows_status(args))
    with status_line(shows_status(args), "flying") as line:
        runs = run_experiment(plan, on_run=line)
    out = Path(args.out)
    timing = {"optimize": f"optimised {spec.speed_mps:g} m/s",
              "speed": f"constant speed {spec.speed_mps:g} m/s",
              "limits": f"within {spec.limit_margin:.0%} of the limits",
              "race": f"race line within {spec.limit_margin:.0%} of the limits"
              }[spec.timing_mode]
    settings = {"track": track.name, "vehicle": plan.vehicle.name,
                "timing": timing, "lap_s": round(traj.duration_s, 3),
                "LQR": f"{spec.lqr_rate_hz:g} Hz",
                "MPC": f"N = {spec.mpc_horizon} at {spec.mpc_rate_hz:g} Hz",
                "disturbance observer": "on" if spec.disturbance_observer else "off",
                "wind": args.wind, "noise": args.noise, "seed": spec.seed}
    doc = write_report(out, f"LQR against MPC on {track.name}", settings, runs, traj, track)
    save_trajectory(out / "trajectory.json", traj)
    failed = [r.key for r in runs if r.result.metrics["outcome"] in FAILED_OUTCOMES]
    if args.json:
        print(json.dumps(finite_json(doc)))
    else:
        for line in doc["findings"]["text"]:
            print(line)
        print(f"wrote {out}/report.md, report.html, metrics.json and the figures")
        if failed:
            print(f"failed flights (crashed or missed a gate): {', '.join(failed)}")
    return EXIT_FLIGHT_FAILED if failed else EXIT_OK


# --- serve and convert ------------------------------------------------------------------------

def cmd_serve(args: argparse.Namespace) -> int:
    from trackdesigner.server.serve import (
        access_for,
        exit_promptly,
        serve_designer,
        serve_headless,
    )

    check_host(args.host)
    if args.data_dir:
        check_output_dir("--data-dir", args.data_dir)
    data_dir = Path(args.data_dir) if args.data_dir else None
    access = access_for(args.host, api_token(args), tuple(dict.fromkeys(args.cors_origin)),
                        args.public_designer)
    if args.headless:
        if args.track:
            raise UsageError("--headless serves the stored tracks and the built-in one; give "
                             "TRACK to the designer (without --headless)")
        if args.public_designer:
            raise UsageError("--public-designer is for the 3D designer, which --headless does "
                             "not run")
        return exit_promptly(serve_headless(args.host, args.api_port, data_dir, access))
    track = load_track_argument(args) if args.track else None
    return exit_promptly(serve_designer(track, args.host, args.port, args.api_port, data_dir,
                                        access))


def cmd_convert(args: argparse.Namespace) -> int:
    from trackdesigner.app.summary import track_warnings
    from trackdesigner.io.files import save_track

    check_output_file("OUT", args.out, (".json",))
    track = load_track_argument(args)
    save_track(args.out, track)
    print(f"wrote {args.out}: {track.name}, {plural(len(track.gates), 'gate')}"
          + (f", {track.laps} laps" if track.laps > 1 else ""))
    for w in track_warnings(track):
        print(f"warning: {w}")
    return EXIT_OK


def _margins_line(m: dict[str, Any]) -> str:
    """The race record's margins in one line."""
    def num(key: str, fmt: str, unit: str) -> str:
        v = m.get(key)
        return "none" if v is None else f"{v:{fmt}} {unit}"
    depth = m.get("min_gate_depth_m")
    out = (f"thrust headroom {num('thrust_headroom_mps2', '.2f', 'm/s^2')}, "
           f"jerk <= {num('max_jerk_mps3', '.0f', 'm/s^3')}, "
           f"tube {m.get('tube0_m', 0.0):.3f} m + {m.get('tube_s', 0.0):.3f} s * speed")
    if "backward_passes" in m:
        out += (f"; min gate depth {'n/a' if depth is None else f'{100 * depth:.1f} cm'}"
                f" ({m['short_gates']} short), {m['backward_passes']} backward passes, "
                f"max jerk {m['max_jerk_mps3_reached']:.0f} m/s^3")
    return out
