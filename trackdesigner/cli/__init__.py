"""The ``trackdesigner`` command line: ``solve``, ``simulate``, ``experiment``, ``serve``,
``convert``, ``sweep``.

Every option is checked before any work starts; a bad one ends with exit code 2 and a message
naming the option (or file) and the reason. Exit codes: 0 done; 1 a failure of the machine
(a write that failed half-way, e.g. a full disk); 2 bad input; 3 the simulated flight crashed
or missed a gate (``simulate``, ``experiment``; the JSON is still printed).

Here: the parser (:func:`build_parser`) and :func:`main`. :mod:`.options` holds the argument
types, the option groups the commands share and the checks made before any work;
:mod:`.commands` the commands and their printers. ``simulate`` and ``experiment`` set up
their flights with :mod:`trackdesigner.app.flight`, as the REST API and the designer do.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from trackdesigner import __version__
from trackdesigner._blas import limit_blas_threads
from trackdesigner.cli.commands import (
    cmd_convert,
    cmd_experiment,
    cmd_serve,
    cmd_simulate,
    cmd_solve,
)
from trackdesigner.cli.options import (
    EXIT_ERROR,
    EXIT_FLIGHT_FAILED,
    EXIT_OK,
    EXIT_USAGE,
    UsageError,
    add_disturbance_arguments,
    add_flight_arguments,
    add_planner_arguments,
    add_track_arguments,
    cors_origin,
    port_number,
    repeat_count,
    token_text,
)
from trackdesigner.cli.sweep import add_sweep_parser
from trackdesigner.core.errors import TrackDesignerError

__all__ = ["EXIT_ERROR", "EXIT_FLIGHT_FAILED", "EXIT_OK", "EXIT_USAGE", "UsageError",
           "build_parser", "main"]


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
    o.add_argument("--repeat", type=repeat_count, default=1, metavar="N",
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
    f.add_argument("--controller", choices=("lqr", "mpc"), default=None,
                   help="outer controller on the flat model (default: mpc with --race, at "
                        "its race preset, else lqr)")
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
    add_sweep_parser(sub)
    v = sub.add_parser(
        "serve", help="run the 3D designer with the REST API (or --headless: the API alone)",
        description="Serve the 3D designer (viser, in the browser: drag a gate's gizmo and "
                    "the spline re-solves while the MPC keeps flying it) and the REST API "
                    "(OpenAPI at /docs) with the live flight streamed on /live/stream. Binds "
                    "127.0.0.1 by default; --host exposes the API on purpose, with a token "
                    "(generated and printed unless --token gives one), while the designer "
                    "stays on 127.0.0.1 unless --public-designer. Ctrl-C stops it.")
    add_track_arguments(v)
    v.add_argument("--headless", action="store_true",
                   help="without the 3D designer (for scripts and CI)")
    v.add_argument("--port", type=port_number, default=8080, metavar="PORT",
                   help="3D designer port; viser moves to the next free one if it is taken "
                        "(default %(default)s)")
    v.add_argument("--host", default="127.0.0.1", help="address to bind (default %(default)s)")
    v.add_argument("--api-port", type=port_number, default=8000, metavar="PORT",
                   help="REST API port; 0 picks a free one (default %(default)s)")
    v.add_argument("--data-dir", metavar="DIR",
                   help="where tracks are stored (default: the user's data directory)")
    s = v.add_argument_group("sharing")
    s.add_argument("--token", type=token_text, metavar="TOKEN",
                   help="require 'Authorization: Bearer TOKEN' on every API route but /health "
                        "(default: $TRACKDESIGNER_TOKEN; off loopback without either, one is "
                        "generated and printed; an option is visible to this machine's other "
                        "users in ps, the variable is not)")
    s.add_argument("--public-designer", action="store_true",
                   help="bind the 3D designer on --host too (it has NO authentication; by "
                        "default it stays on 127.0.0.1: reach it with ssh -L)")
    s.add_argument("--cors-origin", type=cors_origin, action="append", default=[],
                   metavar="ORIGIN",
                   help="allow cross-origin requests from this web origin, "
                        "http(s)://host[:port] (repeatable; default: CORS off)")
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
