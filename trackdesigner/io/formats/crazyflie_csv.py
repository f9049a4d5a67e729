"""Crazyflie piecewise-polynomial CSV, as written by crazyswarm's ``uav_trajectories``
(``genTrajectory``) and read by its ``uav_trajectory.py`` / uploaded to the firmware's
``piecewise`` planner.

Header ``Duration,x^0,...,x^7,y^0,...,y^7,z^0,...,z^7,yaw^0,...,yaw^7``, then one row per
segment: duration (s) and the power-basis coefficients of local segment time (ascending
powers). Positions in metres; yaw in RADIANS (the firmware's ``poly4d_eval`` and
``uav_trajectory.py`` use ``cos(yaw), sin(yaw)`` of the polynomial's value directly). The
format holds degree 7 (8 coefficients) per axis: lower degrees are zero-padded, higher degrees
cannot be written.
"""

from __future__ import annotations

import numpy as np

from trackdesigner.core.errors import InvalidOptionError, InvalidTrajectoryError
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.io.formats._common import MAX_TRAJECTORY_CHARS, number
from trackdesigner.io.formats.trajectory_json import (
    MAX_COEFFICIENT,
    MAX_DURATION_S,
    MAX_SEGMENTS,
    check_finite_trajectory,
    check_gate_times,
)

CSV_DEGREE = 7
AXES = ("x", "y", "z", "yaw")
COLUMNS = ("Duration", *(f"{a}^{j}" for a in AXES for j in range(CSV_DEGREE + 1)))
HEADER = ",".join(COLUMNS)


def _fmt(value: float) -> str:
    """Shortest text that reads back as exactly the same float."""
    text = repr(float(value))
    return "0" if text in ("0.0", "-0.0") else text


def trajectory_to_crazyflie_csv(traj: Trajectory) -> str:
    """The trajectory as Crazyflie CSV text (header + one row per segment, ``\\n`` line ends).

    Raises:
        InvalidOptionError: if the degree exceeds 7 (the Crazyflie ``poly4d`` limit).
        InvalidTrajectoryError: if a coefficient is not finite.
    """
    if traj.degree > CSV_DEGREE:
        raise InvalidOptionError(
            f"the Crazyflie CSV format holds polynomials of degree at most {CSV_DEGREE} "
            f"(8 coefficients per axis); this trajectory has degree {traj.degree}: plan with "
            f"degree <= {CSV_DEGREE} or export JSON instead")
    check_finite_trajectory(traj)
    n = traj.degree + 1
    padded = np.zeros((traj.n_segments, 4, CSV_DEGREE + 1))
    padded[:, :3, :n] = traj.coefficients
    padded[:, 3, :n] = traj.yaw_coefficients
    lines = [HEADER]
    for s in range(traj.n_segments):
        cells = [_fmt(traj.durations_s[s]), *(_fmt(v) for v in padded[s].ravel())]
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"


def _cell(row: int, col: int, text: str) -> float:
    path = f"row {row}, column {COLUMNS[col]}"
    try:
        parsed = float(text)
    except ValueError:
        raise InvalidTrajectoryError(path, f"not a number: {text.strip()[:40]!r}") from None
    limit = MAX_DURATION_S if col == 0 else MAX_COEFFICIENT
    value = number(path, parsed, limit, InvalidTrajectoryError)
    if col == 0 and value <= 0.0:
        raise InvalidTrajectoryError(path, f"segment duration must be positive, got {value:g}")
    return value


def trajectory_from_crazyflie_csv(text: str, gate_times: object = None) -> Trajectory:
    """A degree-7 :class:`Trajectory` from Crazyflie CSV text.

    Args:
        text: Header line then one row of 33 numbers per segment; blank lines are skipped.
        gate_times: Absolute gate passage times (s) to attach (the CSV does not store them);
            default none (an empty array).

    Raises:
        InvalidTrajectoryError: naming the row (1 = first segment) and column of a bad cell,
            or the header.
    """
    if not isinstance(text, str):
        raise InvalidTrajectoryError("", f"expected CSV text, got {type(text).__name__}")
    if len(text) > MAX_TRAJECTORY_CHARS:
        raise InvalidTrajectoryError("", f"document is {len(text)} characters, "
                                         f"the limit is {MAX_TRAJECTORY_CHARS}")
    lines = [(i + 1, ln) for i, ln in enumerate(text.lstrip("\ufeff").splitlines()) if ln.strip()]
    if not lines:
        raise InvalidTrajectoryError("header", "empty file: expected the header " + HEADER[:40])
    header = [c.strip() for c in lines[0][1].split(",")]
    if tuple(header) != COLUMNS:
        diff = next((i for i, (a, b) in enumerate(zip(header, COLUMNS, strict=False)) if a != b),
                    min(len(header), len(COLUMNS)))
        got = header[diff] if diff < len(header) else "(missing)"
        want = COLUMNS[diff] if diff < len(COLUMNS) else "(nothing)"
        raise InvalidTrajectoryError("header", f"column {diff + 1} is {got!r}, expected {want!r}"
                                               f" (the header must be {HEADER[:30]}...)")
    rows = lines[1:]
    if not rows:
        raise InvalidTrajectoryError("row 1", "no segments after the header")
    if len(rows) > MAX_SEGMENTS:
        raise InvalidTrajectoryError("", f"at most {MAX_SEGMENTS} segments, got {len(rows)}")
    data = np.empty((len(rows), len(COLUMNS)))
    for r, (lineno, line) in enumerate(rows, start=1):
        cells = line.split(",")
        if len(cells) != len(COLUMNS):
            raise InvalidTrajectoryError(f"row {r}", f"(line {lineno}) has {len(cells)} "
                                                     f"columns, expected {len(COLUMNS)}")
        data[r - 1] = [_cell(r, c, cell) for c, cell in enumerate(cells)]
    durations = data[:, 0]
    coef = data[:, 1:].reshape(len(rows), 4, CSV_DEGREE + 1)
    times = (np.zeros(0) if gate_times is None
             else check_gate_times("gate_times", gate_times, float(durations.sum())))
    return Trajectory(durations_s=durations, coefficients=coef[:, :3], gate_times_s=times,
                      yaw_coefficients=coef[:, 3])
