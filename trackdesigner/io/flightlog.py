"""Writing a simulated flight: the CSV log and the summary figure (outside core: files)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from trackdesigner.core.sim.simulation import SimResult
from trackdesigner.core.track.model import Track
from trackdesigner.core.vehicle import dynamics as dyn
from trackdesigner.core.vehicle.inner import LOG_COLUMNS
from trackdesigner.io.files import atomic_write_bytes, atomic_write_text

STATE_COLUMNS = ("x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "qw", "qx", "qy", "qz",
                 "p_rad_s", "q_rad_s", "r_rad_s", "rotor1_rad_s", "rotor2_rad_s",
                 "rotor3_rad_s", "rotor4_rad_s")
REFERENCE_COLUMNS = ("x_ref_m", "y_ref_m", "z_ref_m", "vx_ref_mps", "vy_ref_mps", "vz_ref_mps",
                     "yaw_ref_rad")
COMMAND_COLUMNS = ("ax_des_mps2", "ay_des_mps2", "az_des_mps2", "yaw_des_rad",
                   "yaw_rate_ff_rad_s")

DERIVED_COLUMNS = ("tilt_rad",)
"""After the inner loop's (``LOG_COLUMNS``, which end with the setpoint's ``tilt_sp_rad`` and
``saturated``): the flown tilt, the angle of body z from world z, rad."""


def flight_table(result: SimResult) -> tuple[list[str], np.ndarray]:
    """Column names and the (M, C) table of the CSV log: one row per physics step."""
    m = result.times_s.size
    k = np.minimum(np.searchsorted(result.outer_times_s, result.times_s - 1e-12,
                                   side="right") - 1, max(result.commands.shape[0] - 1, 0))
    commands = result.commands[k] if result.commands.size else np.zeros((m, 5))
    q = result.states[:, dyn.QUAT:dyn.QUAT + 4]
    tilt = np.arccos(np.clip(1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1.0, 1.0))
    table = np.column_stack([result.times_s, result.states, result.reference_position,
                             result.reference_velocity, result.reference_yaw, commands,
                             result.inner_log, tilt])
    names = ["t_s", *STATE_COLUMNS, *REFERENCE_COLUMNS, *COMMAND_COLUMNS, *LOG_COLUMNS,
             *DERIVED_COLUMNS]
    return names, table


def write_flight_csv(path: str | Path, result: SimResult) -> None:
    """The flight log as CSV (time, state, reference, commands, rotor speeds), atomically."""
    names, table = flight_table(result)
    buf = io.StringIO()
    buf.write(",".join(names) + "\n")
    np.savetxt(buf, table, delimiter=",", fmt="%.7g")
    atomic_write_text(path, buf.getvalue())


def write_flight_png(path: str | Path, result: SimResult, track: Track, title: str) -> None:
    """Top and side view of the flight against the reference, and the per-axis position
    error, as a PNG, atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pos = result.states[:, dyn.POS:dyn.POS + 3]
    ref = result.reference_position
    t = result.times_s
    fig = plt.figure(figsize=(13, 8), dpi=110)
    grid = fig.add_gridspec(2, 3, height_ratios=(3, 2))
    top = fig.add_subplot(grid[0, 0:2])
    side = fig.add_subplot(grid[0, 2])
    top.plot(ref[:, 0], ref[:, 1], color="tab:green", lw=1.5, label="reference")
    top.plot(pos[:, 0], pos[:, 1], color="tab:blue", lw=1.0, label="flight")
    for g in track.gates:
        c, w = g.center, 0.5 * g.width_m * g.rotation[:, 1]
        top.plot([c[0] - w[0], c[0] + w[0]], [c[1] - w[1], c[1] + w[1]], color="crimson", lw=3)
    if result.crash_reason is not None and pos.size:
        top.plot(*pos[-1, :2], "kx", ms=10, mew=2, label=f"crash: {result.crash_reason.value}")
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.set_title("top view")
    top.legend(loc="best", fontsize=8)
    side.plot(t, ref[:, 2], color="tab:green", lw=1.5, label="reference")
    side.plot(t, pos[:, 2], color="tab:blue", lw=1.0, label="flight")
    side.set_xlabel("t (s)")
    side.set_ylabel("z (m)")
    side.set_title("side view: height")
    for i, axis in enumerate("xyz"):
        ax = fig.add_subplot(grid[1, i])
        ax.plot(t, np.abs(pos[:, i] - ref[:, i]), color="tab:red", lw=0.8)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"|{axis} - {axis}_ref| (m)")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
