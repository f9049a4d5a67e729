"""The command line's options: argument types, the option groups the commands share
(``add_*_arguments``), the checks made before any work starts (:class:`UsageError`) and the
mapping of the options onto a :class:`~trackdesigner.app.flight.FlightSpec`.

Nothing here imports the simulator: ``--help`` and ``convert`` start fast.
"""

from __future__ import annotations

import argparse
import os
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from trackdesigner.core.control.lqr import LQR_RATE_HZ
from trackdesigner.core.control.mpc import RACE_MPC, MPCConfig
from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.polynomial import hermite_order
from trackdesigner.core.planning.minsnap import (
    MIN_GATE_SPEED_MPS,
    SUPPORTED_DEGREES,
    PlannerOptions,
)
from trackdesigner.core.planning.pipeline import (
    DEFAULT_LIMIT_MARGIN,
    DEFAULT_SPEED_MPS,
    RACE_LIMIT_MARGIN,
)
from trackdesigner.core.planning.race import RACE_PIECES
from trackdesigner.core.planning.trajectory import ACCELERATION, DERIVATIVE_NAMES, SNAP
from trackdesigner.core.track.model import Track
from trackdesigner.io.reader import DEFAULT_GATE_LIBRARY, FLIGHTGOGGLES_SUFFIXES

if TYPE_CHECKING:
    from trackdesigner.app.flight import FlightSpec

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_FLIGHT_FAILED = 0, 1, 2, 3
MAX_SEED = 2**32 - 1  # as the REST API's
MAX_SPEED_MPS = 1000.0
MAX_LAP_TIME_S = 1.0e6
MAX_ALPHA = 1.0e12
MAX_DURATION_S = 3600.0  # an hour of flight logged at 1 kHz is ~0.6 GB
MAX_HORIZON = 200  # MPCConfig's limit


class UsageError(Exception):
    """A bad option or path found before any work started: exit 2 with the message."""


# --- argument types ---------------------------------------------------------------------------

def derivative(name: str) -> int:
    """An argparse type: a derivative by name (``snap``) or order (``4``)."""
    if name.isdigit():
        return int(name)
    if name not in DERIVATIVE_NAMES:
        raise argparse.ArgumentTypeError(f"expected one of {', '.join(DERIVATIVE_NAMES)}")
    return DERIVATIVE_NAMES[name]


def positive_up_to(high: float) -> Callable[[str], float]:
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


def fraction(text: str) -> float:
    """An argparse type: a number in [0, 1]."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return v


def option_text(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """An argparse type from a core parser that raises InvalidOptionError."""

    def wrapped(text: str) -> Any:
        try:
            return parse(text)
        except InvalidOptionError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    wrapped.__name__ = parse.__name__
    return wrapped


def int_in(low: int, high: int) -> Callable[[str], int]:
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


repeat_count = int_in(1, 100_000)
port_number = int_in(0, 65535)
seed_number = int_in(0, MAX_SEED)


def rate_hz(text: str) -> float:
    """An argparse type: a control rate, 1-1000 Hz."""
    v = positive_up_to(1000.0)(text)
    if v < 1.0:
        raise argparse.ArgumentTypeError(f"must be 1-1000 Hz, got {text}")
    return v


def wind_text(text: str) -> str:
    """``--wind``, checked now (the text is kept for reports and parsed again when flying)."""
    from trackdesigner.core.sim.disturbances import parse_wind

    option_text(parse_wind)(text)
    return text


def noise_text(text: str) -> str:
    """``--noise``, checked now (kept as text, as ``--wind``)."""
    from trackdesigner.core.sim.disturbances import parse_noise

    option_text(parse_noise)(text)
    return text


_ORIGIN = re.compile(r"(?P<scheme>https?)://"
                     r"(?P<host>\[[0-9a-f:.]+\]|[a-z0-9](?:[a-z0-9.-]*[a-z0-9])?)"
                     r"(?::(?P<port>[0-9]{1,5}))?")
_DEFAULT_PORTS = {"http": 80, "https": 443}


def cors_origin(text: str) -> str:
    """``--cors-origin``: an origin ``http(s)://host[:port]``, as browsers send it (lower
    case, without the scheme's default port)."""
    m = _ORIGIN.fullmatch(text.strip().lower())
    if m is None:
        hint = (" (an origin has no path, not even a trailing /)"
                if re.fullmatch(r"https?://[^/]+/.*", text.strip(), re.IGNORECASE) else "")
        raise argparse.ArgumentTypeError(f"{text!r} is not an origin of the form "
                                         f"http(s)://host[:port]{hint}")
    scheme, host, port = m.group("scheme"), m.group("host"), m.group("port")
    if port is not None and not 1 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r}: the port must be 1-65535, got {port}")
    keep = port is not None and int(port) != _DEFAULT_PORTS[scheme]
    return f"{scheme}://{host}" + (f":{int(port)}" if keep else "")


TOKEN_ENV = "TRACKDESIGNER_TOKEN"


def _token_problem(token: str) -> str | None:
    """What makes ``token`` unusable in a header (never echoing it)."""
    if not token:
        return "is empty"
    if any(not 0x21 <= ord(c) <= 0x7E for c in token):
        return "must be printable ASCII without spaces (it is sent in a header)"
    return None


def token_text(text: str) -> str:
    """``--token``: a token fit for ``Authorization: Bearer`` (the message never shows it)."""
    problem = _token_problem(text)
    if problem is not None:
        raise argparse.ArgumentTypeError(f"the token {problem}")
    return text


def api_token(args: argparse.Namespace) -> str | None:
    """``--token``, else ``$TRACKDESIGNER_TOKEN`` (unset or empty: none)."""
    if args.token is not None:
        return str(args.token)
    token = os.environ.get(TOKEN_ENV, "")
    if not token:
        return None
    problem = _token_problem(token)
    if problem is not None:
        raise UsageError(f"{TOKEN_ENV}: the token {problem}")
    return token


# --- checks before any work -------------------------------------------------------------------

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


# --- the shared option groups -----------------------------------------------------------------

def add_track_arguments(p: argparse.ArgumentParser) -> None:
    """TRACK and --gate-library: every command."""
    p.add_argument("track", nargs="?", metavar="TRACK",
                   help="track file: .json (trackdesigner/track@1), FlightGoggles .yaml or "
                        "lsy_drone_racing .toml; default: the built-in 15-gate track")
    p.add_argument("--gate-library", metavar="FILE",
                   help=f"FlightGoggles gate library (default: {DEFAULT_GATE_LIBRARY} "
                        "beside the challenge file)")


def add_planner_arguments(p: argparse.ArgumentParser) -> None:
    """Timing and planner options, shared by solve, simulate and experiment."""
    t = p.add_argument_group("timing")
    t.add_argument("--speed", type=positive_up_to(MAX_SPEED_MPS), metavar="MPS",
                   help="constant speed along the straight lines between gates (paper); with "
                        "--optimize-time alone: the target mean speed (default "
                        f"{DEFAULT_SPEED_MPS:g}). Without --speed and --optimize-time the "
                        "timing is --within-limits")
    t.add_argument("--optimize-time", action="store_true",
                   help="optimise segment durations: cost + alpha * total time (paper eq. 13)")
    t.add_argument("--within-limits", action="store_true",
                   help="the fastest durations, segment by segment, within --limit-margin of "
                        "the vehicle's limits (thrust, tilt, body rates, yaw rate, speed); "
                        "never slower than the fastest feasible constant speed (the default "
                        "timing)")
    t.add_argument("--race", action="store_true",
                   help="the race line: the lap-time-optimal trajectory within --limit-margin "
                        "of the vehicle's limits, passing anywhere inside each gate's opening "
                        "(shrunk by the drone's radius) or sphere, crossing in the gate's "
                        "direction but not necessarily along its axis (MINCO pieces, L-BFGS; "
                        "seconds to tens of seconds)")
    t.add_argument("--pieces", type=int_in(1, 8), default=None, metavar="K",
                   help=f"polynomial pieces per gate segment of --race, 1-8 (default "
                        f"{RACE_PIECES}; 1 is a quick preview)")
    t.add_argument("--race-gates", choices=("set", "centre"), default=None,
                   help="--race through each gate anywhere in its opening (set, default) or "
                        "through its centre (centre)")
    t.add_argument("--limit-margin", type=positive_up_to(1.0), default=None,
                   metavar="F", help="fraction of every limit --within-limits and --race plan "
                                     f"to, 0 < F <= 1 (default {DEFAULT_LIMIT_MARGIN:g}, with "
                                     f"--race {RACE_LIMIT_MARGIN:g})")
    knob = t.add_mutually_exclusive_group()
    knob.add_argument("--alpha", type=positive_up_to(MAX_ALPHA), metavar="A",
                      help="time weight for --optimize-time (cost units per second)")
    knob.add_argument("--lap-time", type=positive_up_to(MAX_LAP_TIME_S), metavar="S",
                      help="target total time for --optimize-time, seconds")
    q = p.add_argument_group("planner")
    q.add_argument("--degree", type=int, choices=SUPPORTED_DEGREES, default=5,
                   help="polynomial degree per segment (default %(default)s, the paper's)")
    q.add_argument("--minimize", type=derivative, metavar="{acceleration,jerk,snap}",
                   help="derivative whose squared integral is minimised (default snap, or "
                        "the highest the degree has: acceleration for degree 3)")
    q.add_argument("--continuity", type=derivative,
                   metavar="{velocity,acceleration,jerk,snap}",
                   help="highest derivative continuous at junctions (default acceleration, "
                        "or the highest the degree allows, (degree-1)/2: velocity for "
                        "degree 3)")
    q.add_argument("--within-opening", action="store_true",
                   help="pass anywhere in the central part of each gate's opening, not its centre")
    q.add_argument("--opening-fraction", type=fraction, default=0.5, metavar="F",
                   help="usable fraction of width and height with --within-opening "
                        "(default %(default)s)")
    q.add_argument("--min-gate-speed", type=positive_up_to(MAX_SPEED_MPS),
                   default=MIN_GATE_SPEED_MPS,
                   metavar="MPS",
                   help="minimum speed along each gate's axis (default %(default)s)")
    q.add_argument("--no-hover", action="store_true",
                   help="end at the last gate, at speed (the paper); default: brake to rest "
                        "at a hover point after the last passage")
    q.add_argument("--yaw", choices=("auto", "forward", "zero"), default="auto",
                   help="forward: psi = atan2(vy, vx); zero: psi = 0 (the paper); auto: forward "
                        "unless the vehicle's yaw-rate limit is below 1 rad/s (the cpc "
                        "quadrotor's 0.3), then zero (default auto)")
    v = p.add_argument_group("vehicle")
    v.add_argument("--vehicle", default="racer", metavar="NAME|FILE",
                   help="vehicle preset (racer, cpc, cf21B_500, cf2x, crazyflie = cf2x) or a "
                        "vehicle .json file (default %(default)s)")
    v.add_argument("--feasible", action="store_true",
                   help="stretch the timing until the trajectory meets the vehicle's limits")


def add_flight_arguments(f: argparse._ArgumentGroup) -> None:
    """Controller settings shared by simulate and experiment."""
    f.add_argument("--rate", type=rate_hz, metavar="HZ",
                   help=f"outer-loop rate, 1-1000 Hz (default: LQR {LQR_RATE_HZ:g}, "
                        f"MPC {MPCConfig.rate_hz:g}, with --race {RACE_MPC.rate_hz:g})")
    f.add_argument("--horizon", type=int_in(1, MAX_HORIZON), default=None,
                   metavar="N", help=f"MPC prediction steps, 1-{MAX_HORIZON} (default "
                                     f"{MPCConfig.horizon}, with --race {RACE_MPC.horizon}: "
                                     "the same 0.5 s at the race rate)")
    f.add_argument("--paper", action="store_true",
                   help="the paper's MPC set-up: N = 10 at 20 Hz (weights are the paper's "
                        "by default)")
    f.add_argument("--no-drag-compensation", action="store_true",
                   help="do not add the known drag at the reference velocity (paper set-up)")
    f.add_argument("--no-disturbance-observer", action="store_true",
                   help="without the disturbance observer (its estimate of the unmodelled "
                        "acceleration: wind, model errors) in the LQR and the MPC (paper "
                        "set-up)")
    f.add_argument("--ilc", action="store_true",
                   help="learn across laps (iterative learning control): each lap's "
                        "reference is corrected by the last lap's tracking error, on a closed "
                        "track flown for more than one lap; lap_rmse_position_m shows it")


def add_disturbance_arguments(f: argparse._ArgumentGroup) -> None:
    """Wind, noise, seed, time limit and the gate frame: shared by simulate and experiment."""
    f.add_argument("--wind", type=wind_text, default="0,0,0",
                   metavar="VX,VY,VZ[,GUST_STD[,TAU]]",
                   help="mean wind (m/s, world) and optional gusts: standard deviation (m/s) "
                        "and time constant (s) (default %(default)s)")
    f.add_argument("--noise", type=noise_text, default="0", metavar="POS[,VEL[,YAW]]",
                   help="standard deviation of the noise on the state the controller sees: "
                        "position m, velocity m/s, yaw rad (default %(default)s)")
    f.add_argument("--seed", type=seed_number, default=0, metavar="N",
                   help=f"seed of every random draw (wind gusts, noise), 0-{MAX_SEED} "
                        "(default %(default)s)")
    f.add_argument("--duration", type=positive_up_to(MAX_DURATION_S), metavar="S",
                   help="time limit (default: the trajectory's duration + 5 s)")
    f.add_argument("--frame-border", type=positive_up_to(100.0), metavar="M",
                   help="width of every gate's frame around its opening, overriding the "
                        "track's (default: each gate's border, 0.1 m unless the track says); "
                        "touching a frame is a crash")


# --- from the options to the inputs -----------------------------------------------------------

def load_track_argument(args: argparse.Namespace) -> Track:
    """TRACK (default: the built-in track); --gate-library only with a FlightGoggles file."""
    from trackdesigner.io.builtin import default_track
    from trackdesigner.io.files import load_track

    if args.gate_library is not None and (
            args.track is None
            or Path(args.track).suffix.lower() not in FLIGHTGOGGLES_SUFFIXES):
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
                          min_gate_speed_mps=args.min_gate_speed,
                          yaw="forward" if args.yaw == "auto" else args.yaw,
                          hover=not args.no_hover)


def planning_spec(args: argparse.Namespace) -> FlightSpec:
    """The planning part of the spec (timing, planner, vehicle, --feasible): ``solve``'s
    options, the rest at FlightSpec's defaults."""
    from trackdesigner.app.flight import FlightSpec

    return FlightSpec(speed_mps=DEFAULT_SPEED_MPS if args.speed is None else args.speed,
                      vehicle=args.vehicle, feasible=args.feasible,
                      planner=planner_options(args), optimize=args.optimize_time,
                      alpha=args.alpha, lap_time_s=args.lap_time,
                      timing_mode=timing_mode(args), limit_margin=limit_margin(args),
                      auto_yaw=args.yaw == "auto",
                      pieces=RACE_PIECES if args.pieces is None else args.pieces,
                      race_gates=args.race_gates or "set")


def limit_margin(args: argparse.Namespace) -> float:
    """--limit-margin, or its default for the timing (the race line's is higher)."""
    if args.limit_margin is not None:
        return float(args.limit_margin)
    return RACE_LIMIT_MARGIN if args.race else DEFAULT_LIMIT_MARGIN


def timing_mode(args: argparse.Namespace) -> str:
    """``"race"`` with --race, ``"optimize"`` with --optimize-time, ``"speed"`` with --speed
    alone, else ``"limits"`` (--within-limits, or no timing option: the default);
    --within-limits or --race with --speed or --optimize-time is refused."""
    if args.race:
        given = [flag for flag, on in (("--speed", args.speed is not None),
                                        ("--optimize-time", args.optimize_time),
                                        ("--within-limits", args.within_limits),
                                        ("--feasible", args.feasible)) if on]
        if given:
            raise UsageError(f"--race chooses the timing itself: give it without "
                             f"{' and '.join(given)}")
        return "race"
    if args.pieces is not None or args.race_gates is not None:
        raise UsageError("--pieces and --race-gates are options of --race")
    if args.within_limits and (args.speed is not None or args.optimize_time):
        raise UsageError("--within-limits chooses the timing itself: give it without --speed "
                         "and --optimize-time")
    if args.optimize_time:
        return "optimize"
    return "speed" if args.speed is not None else "limits"


def flight_spec(args: argparse.Namespace, controller: str | None = None) -> FlightSpec:
    """The whole spec of ``simulate`` / ``experiment`` (``controller``: None keeps
    FlightSpec's). ``--rate`` sets both controllers' rates; ``--paper`` flies the MPC at
    MPCConfig's defaults (the paper's N = 10 at 20 Hz) whatever ``--horizon`` / ``--rate``;
    ``--race`` at ``RACE_MPC`` unless they are given."""
    from dataclasses import replace

    from trackdesigner.core.sim.disturbances import parse_noise, parse_wind

    spec = planning_spec(args)
    if args.paper:
        horizon, mpc_rate = MPCConfig.horizon, MPCConfig.rate_hz
    else:
        mpc = RACE_MPC if args.race else MPCConfig()
        horizon = args.horizon if args.horizon is not None else mpc.horizon
        mpc_rate = args.rate or mpc.rate_hz
    return replace(spec, controller=controller or spec.controller, wind=parse_wind(args.wind),
                   noise=parse_noise(args.noise), seed=args.seed,
                   drag_compensation=not args.no_drag_compensation,
                   disturbance_observer=not args.no_disturbance_observer, ilc=args.ilc,
                   mpc_horizon=horizon,
                   mpc_rate_hz=mpc_rate, lqr_rate_hz=args.rate or LQR_RATE_HZ,
                   duration_s=args.duration, frame_border_m=args.frame_border)
