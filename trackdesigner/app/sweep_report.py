"""A sweep's files: ``sweep.json`` (the spec, the summary and every run), ``sweep.csv`` (one
flat row per run) and ``report.html`` (self-contained: the summary and three figures as
embedded PNGs: the success rate by perturbation size, the lap-time histogram of the finished
runs and the crash locations on the track's top view).

Every file is rendered first and only then written, each to a temporary name in the same
folder renamed over its own (:func:`~trackdesigner.io.files.atomic_write_bytes`): a failure
leaves no file half-written. Not core: it writes files.
"""

from __future__ import annotations

import base64
import csv
import errno
import html
import io
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trackdesigner.app.summary import OUTCOME_WORDS, crash_words, failure_words
from trackdesigner.app.sweep import OUTCOMES, SweepResult, SweepSpec
from trackdesigner.core.track.model import Track
from trackdesigner.io.files import atomic_write_text
from trackdesigner.io.formats import finite_json

SWEEP_FILES = ("sweep.json", "sweep.csv", "report.html")
SIZE_BINS = 5
REASON_COLOURS = {"gate_frame": "tab:red", "ground": "tab:brown",
                  "out_of_bounds": "tab:purple", "obstacle": "tab:orange"}


# --- the perturbation sizes --------------------------------------------------------------------

def gate_size(spec: SweepSpec, run: dict[str, Any]) -> float | None:
    """How far run's gates moved and turned relative to the allowed ranges, 0-1: the RMS over
    every gate and every perturbed quantity (x, y, z, yaw) of offset / range (0.58 on average
    for uniform draws); None when the gates are not perturbed."""
    p = spec.perturbation
    ranges = np.array([p.gate_xy_m, p.gate_xy_m, p.gate_z_m, p.gate_yaw_deg])
    on = ranges > 0
    if not on.any():
        return None
    d = run["draw"]
    values = np.column_stack([np.asarray(d["gate_offsets_m"], dtype=float).reshape(-1, 3),
                              np.asarray(d["gate_yaw_deg"], dtype=float)])
    if values.size == 0:
        return None
    return float(np.sqrt(np.mean((values[:, on] / ranges[on]) ** 2)))


def mass_error_pct(run: dict[str, Any]) -> float:
    """The flying vehicle's mass error, percent (signed: heavier is positive)."""
    return 100.0 * (float(run["draw"]["mass_factor"]) - 1.0)


# --- the documents ------------------------------------------------------------------------------

def sweep_document(spec: SweepSpec, result: SweepResult) -> dict[str, Any]:
    """``sweep.json``'s content: the spec (track name, flight settings, runs, seed,
    perturbation, backend, workers), the summary and every run's record."""
    return finite_json({
        "format": "trackdesigner/sweep@1",
        "spec": {"track": spec.track.name, "gates": len(spec.track.gates),
                 "flight": spec.flight.to_dict(),
                 "noise": {"position_std_m": spec.flight.noise.position_std_m,
                           "velocity_std_mps": spec.flight.noise.velocity_std_mps,
                           "yaw_std_rad": spec.flight.noise.yaw_std_rad},
                 "vehicle": spec.nominal_vehicle().name,
                 "runs": spec.runs, "seed": spec.seed,
                 "perturbation": spec.perturbation.to_dict(),
                 "max_flight_s": spec.max_flight_s,
                 "backend": result.backend, "workers": result.workers},
        "summary": result.summary,
        "runs": list(result.runs),
    })


CSV_COLUMNS = ("index", "outcome", "crash_reason", "crash_x_m", "crash_y_m", "crash_z_m",
               "crash_time_s", "gates_passed", "gates_total", "lap_time_s", "sim_time_s",
               "rmse_position_m", "max_position_error_m", "mass_factor", "wind_x_mps",
               "wind_y_mps", "wind_z_mps", "flight_seed", "gate_size", "max_gate_offset_m",
               "max_gate_yaw_deg", "wall_time_s", "message")


def _cell(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""
    return value


def sweep_csv(spec: SweepSpec, result: SweepResult) -> str:
    """``sweep.csv``: a header, then one row per run (``CSV_COLUMNS``, then each gate's
    offset ``g<i>_dx_m``, ``g<i>_dy_m``, ``g<i>_dz_m``, ``g<i>_dyaw_deg``); empty cells for
    None."""
    n = len(spec.track.gates)
    gate_cols = [f"g{i}_{k}" for i in range(n) for k in ("dx_m", "dy_m", "dz_m", "dyaw_deg")]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([*CSV_COLUMNS, *gate_cols])
    for r in result.runs:
        d = r["draw"]
        offsets = np.asarray(d["gate_offsets_m"], dtype=float).reshape(-1, 3)
        yaws = np.asarray(d["gate_yaw_deg"], dtype=float)
        crash = r.get("crash_position_m") or [None, None, None]
        row = [r["index"], r["outcome"], r.get("crash_reason"), *crash, r.get("crash_time_s"),
               r["gates_passed"], r["gates_total"], r.get("lap_time_s"), r.get("sim_time_s"),
               r.get("rmse_position_m"), r.get("max_position_error_m"), d["mass_factor"],
               *d["wind_mps"], d["flight_seed"], gate_size(spec, r),
               float(np.abs(offsets).max()) if offsets.size else 0.0,
               float(np.abs(yaws).max()) if yaws.size else 0.0, r.get("wall_time_s"),
               r.get("message")]
        for off, yaw in zip(offsets, yaws, strict=True):
            row += [float(off[0]), float(off[1]), float(off[2]), float(yaw)]
        w.writerow([_cell(c) for c in row])
    return buf.getvalue()


# --- the figures --------------------------------------------------------------------------------

def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _success_by_bins(sizes: np.ndarray, ok: np.ndarray, bins: int
                     ) -> tuple[list[str], list[float], list[int]]:
    """Equal-count bins of ``sizes``: their labels, success rates and counts."""
    order = np.argsort(sizes, kind="stable")
    labels, rates, counts = [], [], []
    for chunk in np.array_split(order, min(bins, sizes.size)):
        if chunk.size == 0:
            continue
        lo, hi = float(sizes[chunk].min()), float(sizes[chunk].max())
        labels.append(f"{lo:.2f}-{hi:.2f}")
        rates.append(float(ok[chunk].mean()))
        counts.append(int(chunk.size))
    return labels, rates, counts


def success_figure(spec: SweepSpec, runs: Sequence[dict[str, Any]]) -> str | None:
    """Success rate (finished runs) by the gates' perturbation size (:func:`gate_size`) and
    by |mass error| (%), in equal-count bins; None when nothing is perturbed."""
    import matplotlib.pyplot as plt

    ok = np.array([r["outcome"] == "finished" for r in runs], dtype=float)
    panels: list[tuple[str, np.ndarray]] = []
    sizes = [gate_size(spec, r) for r in runs]
    if runs and all(s is not None for s in sizes):
        panels.append(("gate perturbation (RMS offset / range)",
                       np.array(sizes, dtype=float)))
    if runs and spec.perturbation.mass_pct > 0:
        panels.append(("|mass error| (%)", np.abs([mass_error_pct(r) for r in runs])))
    if not panels:
        return None
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4), dpi=100,
                             squeeze=False)
    for ax, (title, values) in zip(axes[0], panels, strict=True):
        labels, rates, counts = _success_by_bins(values, ok, SIZE_BINS)
        bars = ax.bar(range(len(rates)), rates, color="tab:green")
        for bar, c in zip(bars, counts, strict=True):
            ax.annotate(f"n={c}", (bar.get_x() + bar.get_width() / 2, bar.get_height()),
                        ha="center", va="bottom", fontsize=8)
        ax.set_xticks(range(len(labels)), labels, rotation=20, fontsize=8)
        ax.set_ylim(0, 1.1)
        ax.set_xlabel(title)
        ax.set_ylabel("success rate")
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle("Success rate by perturbation size")
    fig.tight_layout()
    data = _png(fig)
    plt.close(fig)
    return data


def lap_figure(runs: Sequence[dict[str, Any]]) -> str | None:
    """Histogram of the finished runs' lap times (s); None when none finished."""
    import matplotlib.pyplot as plt

    laps = [float(r["lap_time_s"]) for r in runs
            if r["outcome"] == "finished" and r.get("lap_time_s") is not None]
    if not laps:
        return None
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    ax.hist(laps, bins=min(30, max(5, len(laps) // 3)), color="tab:blue")
    for q, ls in ((50, "-"), (90, "--")):
        ax.axvline(float(np.percentile(laps, q)), color="k", ls=ls, lw=1, label=f"p{q}")
    ax.set_xlabel("lap time (s)")
    ax.set_ylabel("runs")
    ax.set_title(f"Lap times of the {len(laps)} finished runs")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    data = _png(fig)
    plt.close(fig)
    return data


def crash_figure(track: Track, runs: Sequence[dict[str, Any]]) -> str:
    """Top view (x, y, m) of the nominal track: each gate a segment across its width, the
    start, and every crash a marker coloured by its reason."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 7), dpi=100)
    for i, g in enumerate(track.gates):
        c = g.center
        if g.is_sphere:
            ax.add_patch(plt.Circle((c[0], c[1]), float(g.radius_m or 0.0), fill=False,
                                    color="crimson", lw=2))
        else:
            w = 0.5 * g.width_m * g.rotation[:, 1]
            ax.plot([c[0] - w[0], c[0] + w[0]], [c[1] - w[1], c[1] + w[1]], color="crimson",
                    lw=3, solid_capstyle="butt")
        ax.annotate(g.name or str(i), (c[0], c[1]), textcoords="offset points", xytext=(4, 4),
                    fontsize=7, color="crimson")
    centres = track.gate_centres[list(track.passages)]
    ax.plot(centres[:, 0], centres[:, 1], color="0.7", lw=0.8, ls=":", zorder=0)
    if track.start is not None:
        ax.plot(*track.start.position[:2], marker="^", color="k", ls="", label="start")
    by_reason: dict[str, list[list[float]]] = {}
    for r in runs:
        if r["outcome"] == "crashed" and r.get("crash_position_m") is not None:
            by_reason.setdefault(str(r.get("crash_reason")), []).append(r["crash_position_m"])
    for reason, pts in sorted(by_reason.items()):
        a = np.asarray(pts, dtype=float)
        ax.scatter(a[:, 0], a[:, 1], s=24, marker="x", color=REASON_COLOURS.get(reason, "k"),
                   label=f"{failure_words(reason)} ({len(pts)})", zorder=3)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    n = sum(len(p) for p in by_reason.values())
    ax.set_title(f"{track.name}: {n} crash{'es' if n != 1 else ''} (top view)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    data = _png(fig)
    plt.close(fig)
    return data


# --- the report ---------------------------------------------------------------------------------

def _fmt(v: Any, unit: str = "", digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}{unit}"
    return f"{v}{unit}"


def report_html(spec: SweepSpec, result: SweepResult) -> str:
    """``report.html``: the settings, the summary, the figures (base64 PNGs) and the crashes
    and failures (the first 100)."""
    import matplotlib

    matplotlib.use("Agg")
    esc = html.escape
    s, p, f = result.summary, spec.perturbation, spec.flight
    lap = s["lap_time_s"]
    wind = f.wind
    settings = [
        ("track", f"{spec.track.name} ({len(spec.track.gates)} gates)"),
        ("vehicle", spec.nominal_vehicle().name),
        ("controller", f.controller), ("timing", f.timing_mode),
        ("wind", f"{math.hypot(*wind.mean_mps[:2]):.2f} m/s horizontal, random direction per "
                 f"run, vz {wind.mean_mps[2]:g} m/s, gusts {wind.gust_std_mps:g} m/s"),
        ("noise", f"position {f.noise.position_std_m:g} m, velocity "
                  f"{f.noise.velocity_std_mps:g} m/s, yaw {f.noise.yaw_std_rad:g} rad"),
        ("gates", f"+-{p.gate_xy_m:g} m x/y, +-{p.gate_z_m:g} m z, +-{p.gate_yaw_deg:g} deg "
                  "yaw (uniform; the planner knows the perturbed track)"),
        ("mass", f"+-{p.mass_pct:g} % (the controllers keep the nominal model)"),
        ("runs", f"{spec.runs}, seed {spec.seed}, {result.backend} backend, "
                 f"{result.workers} worker{'s' if result.workers != 1 else ''}"),
    ]
    outcomes = s.get("outcomes", {})
    summary = [
        ("success rate", _fmt(s["success_rate"] * 100 if s["success_rate"] is not None
                              else None, " %", 1)),
        ("lap time", f"mean {_fmt(lap['mean'], ' s')}, p50 {_fmt(lap['p50'], ' s')}, "
                     f"p90 {_fmt(lap['p90'], ' s')}"),
        ("outcomes", ", ".join(f"{OUTCOME_WORDS.get(k, k)} {outcomes.get(k, 0)}"
                               for k in OUTCOMES)),
        ("failures", ", ".join(f"{failure_words(k)} {v}" for k, v in s["crash_reasons"].items())
         or "none"),
        ("wall time", f"{_fmt(s['wall_time_s'], ' s', 1)} ({_fmt(s['runs_per_s'], ' runs/s', 2)})"),
    ]
    figures = [("Success rate by perturbation size", success_figure(spec, result.runs),
                "Runs in equal-count bins of the gate perturbation size (the RMS over the "
                "gates of each offset over its allowed range) and of the |mass error|."),
               ("Lap times", lap_figure(result.runs), "The finished runs' lap times (to the "
                                                       "last passage)."),
               ("Crash locations", crash_figure(spec.track, result.runs),
                "The nominal gates from above; each cross is where a run crashed, coloured "
                "by what it hit.")]
    body = [f"<h1>Sweep: {esc(spec.track.name)}</h1>", "<h2>Settings</h2>", _kv(settings),
            "<h2>Summary</h2>", _kv(summary)]
    for title, png, caption in figures:
        body.append(f"<h2>{esc(title)}</h2>")
        if png is None:
            body.append("<p>(nothing to plot)</p>")
        else:
            body.append(f'<figure><img alt="{esc(title)}" src="data:image/png;base64,{png}">'
                        f"<figcaption>{esc(caption)}</figcaption></figure>")
    failed = [r for r in result.runs if r["outcome"] != "finished"]
    if failed:
        body.append("<h2>Runs that did not finish</h2>")
        head = ["run", "outcome", "what", "gates", "where (x, y, z m)"]
        rows = []
        for r in failed[:100]:
            pos = r.get("crash_position_m")
            rows.append([str(r["index"]), OUTCOME_WORDS.get(r["outcome"], r["outcome"]),
                         _what(r),
                         f"{r['gates_passed']}/{r['gates_total']}",
                         ", ".join(f"{x:.2f}" for x in pos) if pos else ""])
        body.append("<table><tr>" + "".join(f"<th>{esc(h)}</th>" for h in head) + "</tr>"
                    + "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in row) + "</tr>"
                              for row in rows) + "</table>")
        if len(failed) > 100:
            body.append(f"<p>... and {len(failed) - 100} more (see sweep.csv).</p>")
    style = ("body{font-family:sans-serif;max-width:1250px;margin:2em auto}"
             "table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ccc;"
             "padding:3px 6px;text-align:left}img{max-width:100%}")
    return ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>trackdesigner sweep: "
            f"{esc(spec.track.name)}</title><style>{style}</style></head><body>\n"
            + "\n".join(body) + "\n</body></html>\n")


def _what(run: dict[str, Any]) -> str:
    """What ended a run that did not finish, in words: "hit the frame of G4" for a crash,
    else the planner's message (or nothing)."""
    if run["outcome"] == "crashed":
        return crash_words(run.get("crash_reason"), run.get("crash_detail"))
    return str(run.get("message") or "")


def _kv(rows: Sequence[tuple[str, str]]) -> str:
    esc = html.escape
    return ("<table>" + "".join(f"<tr><th>{esc(k)}</th><td>{esc(v)}</td></tr>" for k, v in rows)
            + "</table>")


def write_sweep(out_dir: str | os.PathLike[str], spec: SweepSpec, result: SweepResult
                ) -> list[Path]:
    """Write ``sweep.json``, ``sweep.csv`` and ``report.html`` into ``out_dir`` (made if
    missing); the paths written. Everything is rendered before the first write, and each
    file is written atomically. An ``out_dir`` that is a file: NotADirectoryError."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, "is a file, not a directory", str(out))
    doc = json.dumps(sweep_document(spec, result), indent=1, allow_nan=False) + "\n"
    texts = {"sweep.json": doc,
             "sweep.csv": sweep_csv(spec, result),
             "report.html": report_html(spec, result)}
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in SWEEP_FILES:
        atomic_write_text(out / name, texts[name])
        paths.append(out / name)
    return paths
