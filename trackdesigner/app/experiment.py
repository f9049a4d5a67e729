"""``trackdesigner experiment``: LQR against MPC on the same flight, the paper's comparison.

Four runs on one trajectory, vehicle, disturbance set-up and seed: LQR and MPC, each with and
without drag compensation. Writes ``report.md`` and ``report.html`` (the same content),
``metrics.json`` and the figures: per-axis absolute tracking errors in the paper's layout
(Fig. 3/4: x, y, z, vx, vy, vz in row-major order, LQR and MPC on the same scales) and the MPC's
predicted horizon through the sharpest turn (Fig. 5). Not core: it writes files.
"""

from __future__ import annotations

import html
import io
import json
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from trackdesigner.app.flight import Plan, new_simulation
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.sim.simulation import SimResult
from trackdesigner.core.track.model import Track
from trackdesigner.core.vehicle import dynamics as dyn
from trackdesigner.io.files import atomic_write_bytes, atomic_write_text

AXES = ("x", "y", "z", "vx", "vy", "vz")
RUNS = (("lqr", True), ("mpc", True), ("lqr", False), ("mpc", False))


@dataclass(frozen=True)
class Run:
    """One of the four flights."""

    controller: str
    drag_compensation: bool
    result: SimResult

    @property
    def key(self) -> str:
        return f"{self.controller}_{'drag' if self.drag_compensation else 'nodrag'}"

    @property
    def label(self) -> str:
        comp = "with" if self.drag_compensation else "without"
        return f"{self.controller.upper()} {comp} drag compensation"


def axis_errors(res: SimResult) -> np.ndarray:
    """Absolute tracking error per axis (M, 6): x, y, z (m) and vx, vy, vz (m/s)."""
    pos = res.states[:, dyn.POS:dyn.POS + 3] - res.reference_position
    vel = res.states[:, dyn.VEL:dyn.VEL + 3] - res.reference_velocity
    return np.abs(np.column_stack([pos, vel]))


def run_metrics(run: Run) -> dict[str, Any]:
    """The table's numbers for one run (plus the simulate metrics)."""
    res = run.result
    err = axis_errors(res)
    m: dict[str, Any] = {"label": run.label, "controller": run.controller,
                         "drag_compensation": run.drag_compensation}
    for i, a in enumerate(AXES):
        m[f"rmse_{a}"] = float(np.sqrt(np.mean(err[:, i] ** 2))) if err.size else 0.0
        m[f"max_{a}"] = float(err[:, i].max()) if err.size else 0.0
    m.update(res.metrics)
    return m


def sharpest_turn_time(traj: Trajectory) -> float:
    """Time of the largest horizontal curvature of the reference at racing speed (above half
    the median horizontal speed: the slow take-off curls do not count)."""
    t = np.linspace(0.0, traj.duration_s, max(200, int(traj.duration_s * 100)))
    v, a = traj.evaluate_up_to(t, 2)[1:]
    sp = np.hypot(v[:, 0], v[:, 1])
    curv = np.abs(v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / np.maximum(sp, 1e-9) ** 3
    curv[sp < max(1.0, 0.5 * float(np.median(sp)))] = 0.0
    starts = traj.segment_starts_s
    if starts.size > 2:  # the first and last segments end free or start at rest
        curv[(t < starts[1]) | (t > starts[-1])] = 0.0
    return float(t[int(np.argmax(curv))])


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def error_figures(runs: list[Run]) -> dict[str, bytes]:
    """Per drag setting, one figure per controller, the same scales (the paper's Fig. 3/4)."""
    import matplotlib.pyplot as plt

    out = {}
    for comp in (False, True):
        pair = [r for r in runs if r.drag_compensation is comp]
        errs = {r.controller: axis_errors(r.result) for r in pair}
        tops = np.max([e.max(axis=0) for e in errs.values()], axis=0) * 1.05 + 1e-9
        for r in pair:
            fig, axes = plt.subplots(2, 3, figsize=(12, 6), dpi=100, sharex=True)
            for i, ax in enumerate(axes.ravel()):
                ax.plot(r.result.times_s, errs[r.controller][:, i], lw=0.8,
                        color="tab:blue" if r.controller == "mpc" else "tab:orange")
                ax.set_ylim(0, tops[i])
                unit = "m" if i < 3 else "m/s"
                ax.set_title(f"|{AXES[i]} error| ({unit})")
                ax.grid(alpha=0.3)
                if i >= 3:
                    ax.set_xlabel("t (s)")
            fig.suptitle(f"{r.label}: absolute tracking error")
            fig.tight_layout()
            out[f"errors_{r.key}.png"] = _png(fig)
            plt.close(fig)
    return out


def horizon_figure(run: Run, traj: Trajectory, track: Track, window_s: float = 1.5) -> bytes:
    """Top view of the sharpest turn: the whole spline (green), the MPC's predicted horizons
    (blue arrows) and the reference horizons (red), as the paper's Fig. 5."""
    import matplotlib.pyplot as plt

    res = run.result
    tc = sharpest_turn_time(traj)
    fig, ax = plt.subplots(figsize=(8, 7), dpi=100)
    ts = np.linspace(0, traj.duration_s, 4000)
    spline = traj.evaluate(ts)
    ax.plot(spline[:, 0], spline[:, 1], color="tab:green", lw=1.5, label="spline")
    sel = np.flatnonzero(np.abs(res.outer_times_s - tc) <= window_s)
    step = max(1, sel.size // 6)
    for n, k in enumerate(sel[::step]):
        pred, ref = res.predicted[k], res.predicted_reference[k]
        if pred.size == 0:
            continue
        d = np.diff(pred[:, :2], axis=0)
        ax.plot(ref[:, 0], ref[:, 1], color="tab:red", lw=2.5, alpha=0.6, zorder=2,
                label="reference horizon" if n == 0 else None)
        ax.quiver(pred[:-1, 0], pred[:-1, 1], d[:, 0], d[:, 1], angles="xy",
                  scale_units="xy", scale=1, color="tab:blue", width=0.005, zorder=3,
                  label="MPC predicted horizon" if n == 0 else None)
    pos = res.states[:, :2]
    near = np.abs(res.times_s - tc) <= window_s + 0.5
    ax.plot(pos[near, 0], pos[near, 1], color="k", lw=0.8, ls="--", label="flight")
    c = traj.evaluate(tc)
    span = max(5.0, 0.9 * window_s * float(np.linalg.norm(traj.evaluate(tc, 1))))
    ax.set_xlim(c[0] - span, c[0] + span)
    ax.set_ylim(c[1] - span, c[1] + span)
    for g in track.gates:
        w = 0.5 * g.width_m * g.rotation[:, 1]
        ax.plot([g.center[0] - w[0], g.center[0] + w[0]], [g.center[1] - w[1], g.center[1] + w[1]],
                color="crimson", lw=3)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{run.label}: the sharpest turn (t = {tc:.1f} s)")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    data = _png(fig)
    plt.close(fig)
    return data


def run_experiment(plan: Plan, on_run: Callable[[str], object] | None = None) -> list[Run]:
    """The four flights of ``plan`` (its spec's controller and drag compensation replaced),
    each a fresh :func:`~trackdesigner.app.flight.new_simulation` seeded with the spec's seed
    (the same disturbances); ``on_run(words)`` is told each flight as it starts."""
    runs = []
    for i, (name, comp) in enumerate(RUNS):
        if on_run is not None:
            on_run(f"flight {i + 1}/{len(RUNS)}: {name.upper()}"
                   + ("" if comp else ", no drag compensation"))
        spec = replace(plan.spec, controller=name, drag_compensation=comp)
        runs.append(Run(name, comp, new_simulation(replace(plan, spec=spec)).run()))
    return runs


def _table(metrics: list[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    head = ["run", *[f"RMSE {a}" for a in AXES], *[f"max {a}" for a in AXES], "RMSE pos (m)",
            "gates", "crash", "lap (s)", "solve p50 (ms)", "solve p99 (ms)", "fallbacks"]
    rows = []
    for m in metrics:
        lap = ", ".join(f"{x:.2f}" for x in m["lap_times_s"]) or "-"
        rows.append([m["label"], *[f"{m[f'rmse_{a}']:.3f}" for a in AXES],
                     *[f"{m[f'max_{a}']:.3f}" for a in AXES], f"{m['rmse_position_m']:.3f}",
                     f"{m['gates_passed']}/{m['gates_total']}", m["crash_reason"] or "no",
                     lap, f"{m['controller_solve_ms_p50']:.3f}",
                     f"{m['controller_solve_ms_p99']:.3f}", str(m["controller_fallbacks"])])
    return head, rows


def write_report(out: Path, title: str, settings: dict[str, Any], runs: list[Run],
                 traj: Trajectory, track: Track) -> dict[str, Any]:
    """Write every file of the experiment into ``out`` (atomically) and return the metrics."""
    import matplotlib

    matplotlib.use("Agg")
    out.mkdir(parents=True, exist_ok=True)
    metrics = [run_metrics(r) for r in runs]
    by_key = {r.key: m for r, m in zip(runs, metrics, strict=True)}
    figures = error_figures(runs)
    # The paper's set-up (no drag compensation): its errors make the horizons distinguishable.
    paper_mpc = next(r for r in runs if r.controller == "mpc" and not r.drag_compensation)
    figures["horizon_sharpest_turn.png"] = horizon_figure(paper_mpc, traj, track)
    for name, data in figures.items():
        atomic_write_bytes(out / name, data)
    summary = _findings(by_key)
    doc = {"settings": settings, "runs": by_key, "findings": summary}
    atomic_write_text(out / "metrics.json", json.dumps(doc, indent=2) + "\n")
    head, rows = _table(metrics)
    blocks: list[tuple[str, Any]] = [
        ("h1", title),
        ("p", "Settings: " + ", ".join(f"{k} = {v}" for k, v in settings.items()) + "."),
        ("h2", "Results"), ("table", (head, rows)),
        ("h2", "Findings"), *[("li", s) for s in summary["text"]],
        ("h2", "Tracking errors (the paper's Fig. 3 and 4 layout)"),
        ("p", "x, y, z, vx, vy, vz in row-major order; LQR and MPC share each axis's scale."),
    ]
    for comp in ("nodrag", "drag"):
        for c in ("lqr", "mpc"):
            blocks.append(("img", (f"errors_{c}_{comp}.png", by_key[f"{c}_{comp}"]["label"])))
    blocks += [("h2", "The MPC through the sharpest turn (the paper's Fig. 5)"),
               ("p", "Blue arrows: the MPC's predicted horizon; red: the reference over the same "
                     "horizon; green: the whole spline; dashed: the flight."),
               ("img", ("horizon_sharpest_turn.png", paper_mpc.label))]
    atomic_write_text(out / "report.md", _markdown(blocks))
    atomic_write_text(out / "report.html", _html(blocks))
    return doc


def _findings(m: dict[str, dict[str, Any]]) -> dict[str, Any]:
    def ratio(a: str, b: str) -> float:
        den = m[b]["rmse_position_m"]
        return m[a]["rmse_position_m"] / den if den > 0 else float("inf")

    nodrag, drag = ratio("lqr_nodrag", "mpc_nodrag"), ratio("lqr_drag", "mpc_drag")
    text = [
        f"Without drag compensation (the paper's set-up when the disturbance observer is off) "
        f"the LQR's position RMSE is "
        f"{nodrag:.2f}x the MPC's (the paper: about 2x).",
        f"With drag compensation: {drag:.2f}x; MPC position RMSE "
        f"{m['mpc_drag']['rmse_position_m']:.3f} m, "
        f"{m['mpc_drag']['gates_passed']}/{m['mpc_drag']['gates_total']} gates.",
        f"Drag compensation divides the MPC's RMSE by "
        f"{m['mpc_nodrag']['rmse_position_m'] / max(m['mpc_drag']['rmse_position_m'], 1e-12):.1f}"
        f" and the LQR's by "
        f"{m['lqr_nodrag']['rmse_position_m'] / max(m['lqr_drag']['rmse_position_m'], 1e-12):.1f}.",
    ]
    return {"lqr_over_mpc_rmse_nodrag": nodrag, "lqr_over_mpc_rmse_drag": drag, "text": text}


def _markdown(blocks: list[tuple[str, Any]]) -> str:
    lines = []
    for kind, value in blocks:
        if kind == "h1":
            lines += [f"# {value}", ""]
        elif kind == "h2":
            lines += [f"## {value}", ""]
        elif kind == "p":
            lines += [value, ""]
        elif kind == "li":
            lines.append(f"- {value}")
        elif kind == "table":
            head, rows = value
            lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
            lines += ["| " + " | ".join(r) + " |" for r in rows]
            lines.append("")
        elif kind == "img":
            src, alt = value
            lines += ["", f"![{alt}]({src})", ""]
    return "\n".join(lines) + "\n"


def _html(blocks: list[tuple[str, Any]]) -> str:
    esc = html.escape
    body, in_list = [], False
    for kind, value in blocks:
        if kind != "li" and in_list:
            body.append("</ul>")
            in_list = False
        if kind in ("h1", "h2"):
            body.append(f"<{kind}>{esc(value)}</{kind}>")
        elif kind == "p":
            body.append(f"<p>{esc(value)}</p>")
        elif kind == "li":
            if not in_list:
                body.append("<ul>")
                in_list = True
            body.append(f"<li>{esc(value)}</li>")
        elif kind == "table":
            head, rows = value
            body.append("<table><tr>" + "".join(f"<th>{esc(h)}</th>" for h in head) + "</tr>")
            body += ["<tr>" + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>" for r in rows]
            body.append("</table>")
        elif kind == "img":
            src, alt = value
            body.append(f'<figure><img src="{esc(src)}" alt="{esc(alt)}">'
                        f"<figcaption>{esc(alt)}</figcaption></figure>")
    if in_list:
        body.append("</ul>")
    style = ("body{font-family:sans-serif;max-width:1250px;margin:2em auto}"
             "table{border-collapse:collapse;font-size:12px}td,th{border:1px solid #ccc;"
             "padding:3px 6px;text-align:right}img{max-width:100%}")
    return ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>trackdesigner "
            f"experiment</title><style>{style}</style></head><body>\n" + "\n".join(body)
            + "\n</body></html>\n")
