"""The ``trackdesigner/trajectory@1`` JSON document of a piecewise polynomial trajectory.

``coefficients[s][a][j]`` multiplies ``tau**j`` on segment ``s`` for axis ``a`` (world x, y, z in
metres), ``tau`` the local segment time in seconds; ``yaw[s][j]`` likewise in radians;
``durations`` in seconds; ``gate_times`` absolute seconds since the start of the flight.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from trackdesigner.core.errors import InvalidTrajectoryError
from trackdesigner.core.planning.trajectory import NO_YAW, Trajectory
from trackdesigner.io.formats._common import (
    MAX_TRAJECTORY_CHARS,
    array,
    check_keys,
    integer,
    mapping,
    number,
    numbers,
    type_name,
)
from trackdesigner.io.formats.track_json import parse_json_text

TRAJECTORY_FORMAT = "trackdesigner/trajectory@1"
MAX_DEGREE = 20
MAX_SEGMENTS = 100_001  # 1,000 gates x 100 laps, plus the take-off segment
MAX_DURATION_S = 1.0e6
MAX_COEFFICIENT = 1.0e300  # coefficients of high powers of short segments can be large
TRAJECTORY_KEYS = ("format", "degree", "durations", "coefficients", "gate_times", "yaw", "cost")
_E = InvalidTrajectoryError


def check_gate_times(path: str, values: object, total_s: float) -> np.ndarray:
    """Gate passage times: finite, in [0, total duration], non-decreasing; shape (P,)."""
    raw = array(path, values, MAX_SEGMENTS + 1, _E)
    times = numbers(path, raw, len(raw), MAX_DURATION_S * MAX_SEGMENTS, _E)
    slack = 1e-9 * max(1.0, total_s)
    for i, t in enumerate(times):
        if not -slack <= t <= total_s + slack:
            raise _E(f"{path}[{i}]", f"must lie within the flight [0, {total_s:g}] s, got {t:g}")
        if i and t < times[i - 1]:
            raise _E(f"{path}[{i}]", "gate times must not decrease")
    return times


def check_finite_trajectory(traj: Trajectory) -> None:
    """Refuse a trajectory with non-finite coefficients (JSON and CSV cannot hold them)."""
    for key, arr in (("coefficients", traj.coefficients), ("yaw", traj.yaw_coefficients),
                     ("gate_times", traj.gate_times_s)):
        if not np.all(np.isfinite(arr)):
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
            raise _E(key + "".join(f"[{i}]" for i in bad), "must be finite")


def trajectory_to_dict(traj: Trajectory) -> dict[str, Any]:
    """A JSON-ready ``trackdesigner/trajectory@1`` document of ``traj`` (``cost`` only if finite).

    Raises:
        InvalidTrajectoryError: if a coefficient or gate time is not finite.
    """
    check_finite_trajectory(traj)
    out: dict[str, Any] = {
        "format": TRAJECTORY_FORMAT,
        "degree": int(traj.degree),
        "durations": traj.durations_s.tolist(),
        "coefficients": traj.coefficients.tolist(),
        "gate_times": traj.gate_times_s.tolist(),
        "yaw": traj.yaw_coefficients.tolist(),
    }
    if math.isfinite(traj.cost):
        out["cost"] = float(traj.cost)
    return out


def _matrix(path: str, value: object, rows: int, cols: int, what: str) -> np.ndarray:
    """A (rows, cols) float array from nested lists; ``what`` names the rows in errors."""
    raw = array(path, value, rows, _E)
    if len(raw) != rows:
        raise _E(path, f"must have {rows} {what}, got {len(raw)}")
    return np.array([numbers(f"{path}[{i}]", r, cols, MAX_COEFFICIENT, _E)
                     for i, r in enumerate(raw)]).reshape(rows, cols)


def trajectory_from_dict(doc: object) -> Trajectory:
    """A :class:`Trajectory` from a parsed trajectory@1 document.

    Raises:
        InvalidTrajectoryError: naming the field, e.g. ``coefficients[2][1][5]``.
    """
    d = mapping("", doc, _E)
    check_keys("", d, TRAJECTORY_KEYS,
               required=("degree", "durations", "coefficients", "gate_times"), err=_E)
    if "format" in d and d["format"] != TRAJECTORY_FORMAT:
        fmt = d["format"]
        shown = repr(fmt)[:80] if isinstance(fmt, str) else type_name(fmt)
        raise _E("format", f"unsupported format {shown} (expected {TRAJECTORY_FORMAT!r})")
    degree = integer("degree", d["degree"], 0, MAX_DEGREE, _E)
    raw_durations = array("durations", d["durations"], MAX_SEGMENTS, _E, min_len=1)
    n_seg = len(raw_durations)
    durations = numbers("durations", raw_durations, n_seg, MAX_DURATION_S, _E)
    for i, dt in enumerate(durations):
        if dt <= 0.0:
            raise _E(f"durations[{i}]", f"must be positive, got {dt:g}")
    raw_coef = array("coefficients", d["coefficients"], MAX_SEGMENTS, _E)
    if len(raw_coef) != n_seg:
        raise _E("coefficients", f"must have one entry per duration ({n_seg}), "
                                 f"got {len(raw_coef)}")
    coef = np.stack([_matrix(f"coefficients[{s}]", seg, 3, degree + 1, "axes (x, y, z)")
                     for s, seg in enumerate(raw_coef)])
    yaw = NO_YAW
    if d.get("yaw") is not None:
        yaw = _matrix("yaw", d["yaw"], n_seg, degree + 1, "segments (one per duration)")
    cost = float("nan")
    if d.get("cost") is not None:
        cost = number("cost", d["cost"], 1.0e300, _E)
    total = float(np.sum(durations))
    gate_times = check_gate_times("gate_times", d["gate_times"], total)
    return Trajectory(durations_s=durations, coefficients=coef, gate_times_s=gate_times,
                      yaw_coefficients=yaw,
                      cost=cost)


def trajectory_from_json_text(text: str) -> Trajectory:
    """:func:`trajectory_from_dict` of JSON text (syntax errors as InvalidTrajectoryError)."""
    return trajectory_from_dict(parse_json_text(text, InvalidTrajectoryError,
                                                MAX_TRAJECTORY_CHARS))


def trajectory_to_json_text(traj: Trajectory) -> str:
    """Compact JSON of :func:`trajectory_to_dict` (floats written exactly), ending in a newline."""
    return json.dumps(trajectory_to_dict(traj), allow_nan=False) + "\n"
