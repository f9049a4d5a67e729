"""``trackdesigner sweep``: the same flight many times with randomised gates, mass, wind
direction and disturbance seeds (:mod:`trackdesigner.app.sweep`), in parallel processes or
on a Ray cluster; a summary, and with ``--out`` sweep.json, sweep.csv and report.html.

TRACK, the timing, planner, vehicle, flight and disturbance options are ``simulate``'s
(:mod:`.options`); ``--seed`` seeds the whole sweep (run i draws from ``[seed, i]``).
Exit codes: 0 the sweep ran (whatever its runs' outcomes), 2 bad input, 1 a failed write.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

from trackdesigner.cli.options import (
    EXIT_OK,
    MAX_DURATION_S,
    UsageError,
    add_disturbance_arguments,
    add_flight_arguments,
    add_planner_arguments,
    add_track_arguments,
    check_output_dir,
    int_in,
)
from trackdesigner.io.formats import finite_json

if TYPE_CHECKING:
    from trackdesigner.app.sweep import Progress, SweepSpec

MAX_SWEEP_RUNS = 100_000
MAX_WORKERS = 1024


LSY_LEVEL2 = "lsy-level2"  # --perturb-gates: lsy_drone_racing's level 2, exactly


def perturb_gates(text: str) -> tuple[float, float, float]:
    """An argparse type: ``XY,Z,YAW_DEG``, three numbers (m, m, degrees; the ranges are
    checked by :class:`~trackdesigner.app.sweep.Perturbation`), or ``lsy-level2``
    (0.15 m, 0.1 m and 0.2 rad, lsy_drone_racing's level 2)."""
    if text.strip().lower() == LSY_LEVEL2:
        from trackdesigner.app.sweep import Perturbation

        p = Perturbation.lsy_level2()
        return p.gate_xy_m, p.gate_z_m, p.gate_yaw_deg
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected XY,Z,YAW_DEG (three numbers: metres, "
                                         f"metres, degrees) or {LSY_LEVEL2}, got {text!r}")
    try:
        xy, z, yaw = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected three numbers XY,Z,YAW_DEG, got "
                                         f"{text!r}") from None
    return xy, z, yaw


def percent(text: str) -> float:
    """An argparse type: a number (checked by the Perturbation)."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def add_sweep_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``sweep`` on the subparsers ``sub`` (``parser.add_subparsers()``'s result);
    the new parser (its defaults: ``func=cmd_sweep``, ``parser``)."""
    s = sub.add_parser(
        "sweep", help="fly a track many times with randomised gates, mass and wind: "
                      "success rate, lap times, crash locations",
        description="Plan and fly TRACK --runs times, each run with its gates moved and "
                    "turned at random (--perturb-gates), the vehicle's mass off "
                    "(--perturb-mass), the mean wind from a random direction and its own "
                    "gusts and noise, all drawn from --seed and the run's index (reproducible "
                    "whichever backend ran it). The planner knows the perturbed track. "
                    "Example: trackdesigner sweep --runs 100 --perturb-gates lsy-level2 "
                    "--perturb-mass 10 --wind 2,0,0,1 --noise 0.02 --out sweep/")
    add_track_arguments(s)
    add_planner_arguments(s)
    f = s.add_argument_group("flight")
    f.add_argument("--controller", choices=("lqr", "mpc"), default="mpc",
                   help="outer controller on the flat model (default %(default)s)")
    add_flight_arguments(f)
    add_disturbance_arguments(f)  # --wind, --noise, --seed (the sweep's), --duration, ...
    w = s.add_argument_group("sweep")
    w.add_argument("--runs", type=int_in(1, MAX_SWEEP_RUNS), default=100, metavar="N",
                   help=f"how many flights, 1-{MAX_SWEEP_RUNS} (default %(default)s)")
    w.add_argument("--workers", type=int_in(1, MAX_WORKERS), default=None, metavar="K",
                   help="parallel processes (or a local Ray's CPUs); 1 runs them one after "
                        "the other in this process (default: the CPU count)")
    w.add_argument("--backend", choices=("process", "ray"), default="process",
                   help="process: a process pool on this machine (default); ray: Ray tasks "
                        '(pip install "trackdesigner[ray]"), on a local Ray unless '
                        "--ray-address")
    w.add_argument("--ray-address", metavar="ADDR",
                   help="the Ray cluster to submit to (e.g. ray://head:10001 or auto); "
                        "with --backend ray")
    w.add_argument("--perturb-gates", type=perturb_gates, default=(0.0, 0.0, 0.0),
                   metavar="XY,Z,YAW_DEG",
                   help="move every gate by up to XY m along x and y and Z m along z, and "
                        "turn it by up to YAW_DEG degrees about the vertical, uniformly; "
                        f"{LSY_LEVEL2}: lsy_drone_racing's level 2 (0.15 m, 0.1 m, 0.2 rad "
                        "= 11.46 degrees; default 0,0,0)")
    w.add_argument("--perturb-mass", type=percent, default=0.0, metavar="PCT",
                   help="the flying vehicle's mass off by up to PCT %% (uniform; the "
                        "controllers keep the nominal model; default 0)")
    o = s.add_argument_group("output")
    o.add_argument("--out", metavar="DIR",
                   help="write sweep.json (every run), sweep.csv and report.html (figures)")
    o.add_argument("--json", action="store_true",
                   help="print the summary as one JSON object")
    s.set_defaults(func=cmd_sweep, parser=s)
    return s


def sweep_spec_from_arguments(args: argparse.Namespace) -> SweepSpec:
    """The :class:`~trackdesigner.app.sweep.SweepSpec` of the options, after the nominal
    flight planned (bad options and tracks are refused before any run starts)."""
    from trackdesigner.app.sweep import Perturbation, SweepSpec
    from trackdesigner.cli.commands import plan_from_arguments
    from trackdesigner.core.errors import InvalidOptionError

    xy, z, yaw = args.perturb_gates
    try:
        perturbation = Perturbation(gate_xy_m=xy, gate_z_m=z, gate_yaw_deg=yaw,
                                    mass_pct=args.perturb_mass)
    except InvalidOptionError as exc:
        raise UsageError(str(exc)) from None
    plan = plan_from_arguments(args, args.controller)
    try:
        spec = SweepSpec(plan.track, plan.spec, runs=args.runs, seed=args.seed,
                         perturbation=perturbation, max_flight_s=MAX_DURATION_S,
                         vehicle=plan.vehicle)
        spec.check()
    except InvalidOptionError as exc:
        raise UsageError(str(exc)) from None
    return spec


def cmd_sweep(args: argparse.Namespace) -> int:
    from trackdesigner.app.sweep import require_ray, run_sweep
    from trackdesigner.app.warmup import notice_if_compiling
    from trackdesigner.core.errors import InvalidOptionError

    if args.ray_address is not None and args.backend != "ray":
        raise UsageError("--ray-address is for --backend ray")
    if args.backend == "ray":
        try:
            require_ray()
        except InvalidOptionError as exc:
            raise UsageError(str(exc)) from None
    if args.out:
        check_output_dir("--out", args.out)
    spec = sweep_spec_from_arguments(args)
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    show = sys.stderr.isatty() or not args.json
    notice_if_compiling(quiet=not show)
    with _progress_bar(spec.runs, min(workers, spec.runs), show) as progress:
        result = run_sweep(spec, workers=workers, backend=args.backend,
                           ray_address=args.ray_address, progress=progress)
    summary = dict(result.summary)
    if args.out:
        from trackdesigner.app.sweep_report import write_sweep

        write_sweep(args.out, spec, result)
        summary["out"] = str(args.out)
    if args.json:
        print(json.dumps(finite_json(summary)))
    else:
        print_sweep(summary, result.backend, result.workers)
    return EXIT_OK


@contextmanager
def _progress_bar(total: int, parallel: int, show: bool) -> Iterator[Progress | None]:
    """The finished runs on stderr (:class:`~.status.StatusLine`: a status line on a
    terminal, a line every few seconds off one, repeated with the elapsed time while a long
    run goes on); None: nothing shown."""
    if not show:
        yield None
        return
    from trackdesigner.cli.status import StatusLine

    def words(done: int) -> str:
        going = min(parallel, total - done)
        return f"sweep: {done}/{total} runs done, {going} in progress"

    with StatusLine(first=words(0)) as line:
        def progress(done: int, total_: int) -> None:
            line(words(done))
        yield progress


def print_sweep(s: dict[str, Any], backend: str, workers: int) -> None:
    """The human summary (the ways runs failed in words: "hit a gate's frame 2")."""
    from trackdesigner.app.summary import failure_words

    lap = s["lap_time_s"]

    def sec(v: float | None) -> str:
        return "-" if v is None else f"{v:.2f} s"

    rate = s["success_rate"]
    finished = s["outcomes"]["finished"]
    speed = "-" if s["runs_per_s"] is None else f"{s['runs_per_s']:.2f}"
    lines = [
        f"success        {finished}/{s['runs']} finished ({100 * rate:.1f} %)",
        f"lap time       mean {sec(lap['mean'])}, p50 {sec(lap['p50'])}, "
        f"p90 {sec(lap['p90'])}",
        "failures       " + (", ".join(f"{failure_words(k)} {v}"
                                       for k, v in s["crash_reasons"].items()) or "none"),
        f"time           {s['wall_time_s']:.1f} s wall, {speed} runs/s "
        f"({backend}, {workers} worker{'s' if workers != 1 else ''})",
    ]
    if "out" in s:
        lines.append(f"wrote          {s['out']}/sweep.json, sweep.csv, report.html")
    print("\n".join(lines))
