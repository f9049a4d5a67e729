"""Draw ``docs/track.png``: the built-in track and its planned trajectory.

Usage: ``python docs/make_figures.py [--out PATH]``. The track is solved with
``plan_trajectory`` at its defaults (minimum snap, constant 8 m/s, forward yaw). Left: top view
(x-y, equal aspect) with the gates as segments of their width across their axis, named, and
the start pose; right: height against distance along the path with each gate's opening. The
trajectory is coloured by speed.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize

from trackdesigner._blas import limit_blas_threads
from trackdesigner.core.planning.pipeline import plan_trajectory
from trackdesigner.core.planning.trajectory import VELOCITY, arc_length_m
from trackdesigner.io.builtin import default_track

DPI = 120
SIZE_PX = (1400, 600)
SAMPLE_DT_S = 0.01
CMAP = "turbo"


def speed_line(x: np.ndarray, y: np.ndarray, speed: np.ndarray, norm: Normalize
               ) -> LineCollection:
    """A polyline coloured segment by segment by the mean speed of its two ends."""
    pts = np.stack([x, y], axis=1)
    segs = np.stack([pts[:-1], pts[1:]], axis=1)
    lc = LineCollection(segs, cmap=CMAP, norm=norm, linewidths=2.2, zorder=2)
    lc.set_array(0.5 * (speed[:-1] + speed[1:]))
    return lc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "track.png")
    args = ap.parse_args(argv)
    limit_blas_threads()

    track = default_track()
    traj = plan_trajectory(track).trajectory
    t, pos = traj.sample(SAMPLE_DT_S)
    speed = np.linalg.norm(traj.evaluate(t, VELOCITY), axis=-1)
    dist = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))))
    length = arc_length_m(traj)
    norm = Normalize(0.0, float(np.ceil(speed.max())))

    fig = plt.figure(figsize=(SIZE_PX[0] / DPI, SIZE_PX[1] / DPI), dpi=DPI,
                     layout="constrained")
    top, side, cax = fig.subplots(1, 3, width_ratios=[1.25, 1.0, 0.035])

    # Top view.
    lc = speed_line(pos[:, 0], pos[:, 1], speed, norm)
    top.add_collection(lc)
    centre = track.gate_centres.mean(axis=0)
    start_xy = None if track.start is None else np.array(track.start.position[:2])
    for g in track.gates:
        c, w = np.array(g.position), g.rotation[:, 1] * 0.5 * g.width_m
        top.plot([c[0] - w[0], c[0] + w[0]], [c[1] - w[1], c[1] + w[1]], color="crimson",
                 lw=5, solid_capstyle="butt", zorder=3)
        side_dir = g.rotation[:2, 1] / max(np.linalg.norm(g.rotation[:2, 1]), 1e-9)
        if side_dir @ (c[:2] - centre[:2]) < 0:
            side_dir = -side_dir  # label on the outer side of the course...
        if start_xy is not None and np.linalg.norm(c[:2] + 4 * side_dir - start_xy) < 6:
            side_dir = -side_dir  # ...unless the start marker is there
        top.annotate(g.name or "", c[:2], xytext=1.7 * side_dir, textcoords="offset fontsize",
                     ha="center", va="center", fontsize=8, color="crimson", zorder=4)
    if track.start is not None:
        s, yaw = track.start.position, track.start.yaw_rad
        top.plot(s[0], s[1], marker="s", ms=7, color="black", zorder=4,
                 label="start (at rest) and heading")
        top.annotate("", xy=(s[0] + 8 * np.cos(yaw), s[1] + 8 * np.sin(yaw)), xytext=s[:2],
                     arrowprops={"arrowstyle": "-|>", "color": "black", "lw": 1.5}, zorder=4)
    top.plot([], [], color="crimson", lw=5, label="gate opening (true width)")
    lo, hi = track.bounds(margin_m=5.0)
    top.set_xlim(lo[0], hi[0])
    top.set_ylim(lo[1], hi[1])
    top.set_aspect("equal")
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.set_title("Top view")
    top.grid(alpha=0.3)
    top.legend(loc="lower right", fontsize=8, framealpha=0.9)

    # Side view: height along the path.
    side.add_collection(speed_line(dist, pos[:, 2], speed, norm))
    off = int(track.start is not None)
    for i, tg in enumerate(traj.gate_times_s):
        g = track.gates[track.passages[i]]
        d = float(np.interp(tg, t, dist))
        z = g.position[2]
        side.plot([d, d], [z - 0.5 * g.height_m, z + 0.5 * g.height_m], color="crimson",
                  lw=3.5, solid_capstyle="butt", zorder=3)
        side.annotate(g.name or "", (d, z + 0.5 * g.height_m), xytext=(0, 4),
                      textcoords="offset points", ha="center", fontsize=8, color="crimson")
    if off:
        side.plot(0.0, track.start.position[2], marker="s", ms=7, color="black", zorder=4)
    side.set_xlim(-0.02 * dist[-1], 1.02 * dist[-1])
    zmin, zmax = float(pos[:, 2].min()), float(pos[:, 2].max())
    side.set_ylim(min(0.0, zmin - 0.5), zmax + 2.0)
    side.set_xlabel("distance along the path (m)")
    side.set_ylabel("z (m)")
    side.set_title("Side view: height along the path (gate openings in red)")
    side.grid(alpha=0.3)

    fig.colorbar(lc, cax=cax, label="speed (m/s)")
    fig.suptitle(f"{track.name}: {len(track.gates)} gates, lap {traj.duration_s:.2f} s, "
                 f"{length:.0f} m, mean speed {length / traj.duration_s:.2f} m/s "
                 "(minimum snap, constant 8 m/s timing)", fontsize=12)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=DPI)
    plt.close(fig)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
