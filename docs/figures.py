"""The registry of prose figures: every figure in README.md and docs/*.md that a
``trackdesigner`` command gives, with the command that gives it.

Each :class:`Figure` is a piece of a doc's text with ``{placeholder:format}`` where its
figures stand. ``python docs/update_figures.py`` runs each entry's command with ``--json``
and writes the formatted values in place of the numbers (the text around them is kept);
``tests/test_doc_figures.py`` checks the quick ones against the docs, and that every entry's
text is in its doc exactly once. A placeholder is a JSON path into the command's output
(``within_limits.constant_lap_time_s``, ``runs.mpc_drag.rmse_position_m``, ``[0]`` for list
items), or a name in ``values`` mapped to a path or to a function of the output. When
``command`` is a dict of named commands, a path starts with the command's name.

In the text, any run of whitespace matches any other (prose may wrap anywhere); ``{{``
and ``}}`` are literal braces. Formats: ``.Nf`` numbers (compared within ``rel``, or
``abs_floor``, or half a unit of the last digit written, whichever is widest), ``d`` counts
(equal), ``s`` words (equal).

``slow``: over about 30 s on the 2-core development machine (race lines, sweeps, the lsy
2025/26 plan); run only by ``update_figures.py --slow``, the tests check their text only.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

T = "trackdesigner/data/tracks/"


@dataclasses.dataclass(frozen=True)
class Figure:
    doc: str
    text: str
    command: str | Mapping[str, str]
    values: Mapping[str, str | Callable[[Any], Any]] = dataclasses.field(default_factory=dict)
    rel: float = 0.2
    abs_floor: float = 0.002
    slow: bool = False


def _pct(x: float) -> float:
    return 100.0 * x


def _reason(data: Any) -> str:
    """The stop reason of the within-limits timing, as planner.md's table words it."""
    reason = data["within_limits"]["reason"]
    if "within 3%" in reason:
        return "within 3 %"
    if "0.2%" in reason:
        return "< 0.2 % in 4 rounds"
    return "at the cap" if "cap" in reason else reason


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"


def _frames(data: Any) -> int:
    return int(data["crash_reasons"].get("gate_frame", 0))


BUILTIN_SWEEP = ("sweep --vehicle racer --runs 100 --workers 2 --perturb-gates lsy-level2 "
                 "--perturb-mass 10 --wind 2,0,0,1 --noise 0.02")
ALPHAPILOT_SWEEP = (f"sweep {T}alphapilot_2019_final_challenge.json --vehicle racer --runs 100 "
                    "--workers 2 --perturb-gates lsy-level2 --perturb-mass 10 --wind 2,0,0,1 "
                    "--noise 0.02")
LSY_SWEEP = (f"sweep {T}lsy_drone_racing_2025_26.json --vehicle crazyflie --race --race-gates "
             "centre --limit-margin 0.8 --horizon 50 --rate 100 --runs 100 --workers 2 "
             "--perturb-gates lsy-level2 --perturb-mass 10")
LSY_2526 = f"solve {T}lsy_drone_racing_2025_26.json --vehicle crazyflie"
CHALLENGE_HARD = f"solve {T}flightgoggles_challenge_hard.json"
LSY_2025 = "solve tests/data/lsy-2025.json --vehicle crazyflie"
EXPERIMENT = "experiment --speed 11 --out {out}"
EXPERIMENT_PAPER = "experiment --speed 11 --no-disturbance-observer --out {out}"
SPLIT_S = f"solve {T}uzh_split_s_cpc_waypoints.json --vehicle cpc --race --no-hover"

FIGURES: list[Figure] = [
    # --- README.md: solve -------------------------------------------------------------------
    Figure("README.md",
           "Built-in track, racer: {lap_time_s:.2f} s within limits against "
           "{within_limits.constant_lap_time_s:.2f} s at the best constant speed",
           "solve"),
    Figure("README.md", "and {lap_time_s:.2f} s at 8 m/s;", "solve --speed 8"),
    Figure("README.md",
           "lsy 2025/26 (`trackdesigner/data/tracks`) with the crazyflie {lap_time_s:.2f} s "
           "against {within_limits.constant_lap_time_s:.2f} s;", LSY_2526, slow=True),
    Figure("README.md",
           "FlightGoggles challenge_hard {lap_time_s:.2f} s against "
           "{within_limits.constant_lap_time_s:.2f} s.", CHALLENGE_HARD),
    Figure("README.md",
           "the `cpc` quadrotor: {lap_time_s:.2f} s, {above:.1f} % above CPC's time-optimal "
           "17.56 s", SPLIT_S, values={"above": lambda d: 100 * (d["lap_time_s"] / 17.56 - 1)},
           slow=True),
    # --- README.md: simulate, the observer, the experiment ------------------------------------
    Figure("README.md", "calm, {on.rmse_position_m:.3f} m ({off.rmse_position_m:.3f} m).",
           {"on": "simulate --controller mpc",
            "off": "simulate --controller mpc --no-disturbance-observer"}, abs_floor=0.001),
    Figure("README.md",
           "The built-in track at 11 m/s: MPC position RMSE {runs.mpc_drag.rmse_position_m:.3f} "
           "m (LQR {runs.lqr_drag.rmse_position_m:.3f} m), every gate passed", EXPERIMENT,
           abs_floor=0.001),
    # --- README.md: sweeps (100 runs each) ----------------------------------------------------
    Figure("README.md", "track {builtin:.0f} % finished and AlphaPilot {alphapilot:.0f} %",
           {"builtin": BUILTIN_SWEEP, "alphapilot": ALPHAPILOT_SWEEP},
           values={"builtin": lambda d: _pct(d["builtin"]["success_rate"]),
                   "alphapilot": lambda d: _pct(d["alphapilot"]["success_rate"])},
           rel=0.03, slow=True),
    Figure("README.md", "{success:.0f} % at a mean lap of {lap_time_s.mean:.2f} s", LSY_SWEEP,
           values={"success": lambda d: _pct(d["success_rate"])}, rel=0.03, slow=True),
    # --- README.md: published race layouts, the shallow-pass re-plan ------------------------
    Figure("README.md", "The second plan is {lap_time_s:.2f} s instead of 64.86 s, flown clean.",
           f"solve {T}uzh_split_s_togt_gates.json --vehicle cpc", slow=True),  # 20 s loaded
    Figure("README.md",
           "AlphaPilot's first and tenth gates were passed the same way: {lap_time_s:.2f} s "
           "instead of 41.41 s.", f"solve {T}alphapilot_2019_final_challenge.json"),
    Figure("README.md", "Its second plan is slower, {lap_time_s:.2f} s against 27.94 s",
           LSY_2526, slow=True),
    Figure("README.md", "IROS flies {lap_time_s:.2f} s with `--no-hover`",
           f"solve {T}iros2022_safe_control_gym.json --vehicle crazyflie --no-hover"),
    Figure("README.md", "(preview 0.40 s: {lap_time_s:.2f} s)", SPLIT_S + " --pieces 1"),
    # --- docs/planner.md: the within-limits timing ------------------------------------------
    *(Figure("docs/planner.md",
             f"| {row} | {{lap_time_s:.2f}} s | {{within_limits.constant_lap_time_s:.2f}} s "
             "({within_limits.constant_speed_mps:.2f} m/s) | {within_limits.iterations:d}, "
             "{reason:s} | {feasible:s} |", cmd,
             values={"reason": _reason, "feasible": lambda d: _yes(d["feasible"])})
      for row, cmd in (("built-in (Lakeside 15), racer", "solve"),
                       ("lsy-2025, crazyflie", LSY_2025),
                       ("FlightGoggles challenge_hard, racer", CHALLENGE_HARD))),
    Figure("docs/planner.md", "as the margin shrinks (0.8: {b.lap_time_s:.2f} s, 0.7: "
           "{a.lap_time_s:.2f} s)",
           {"a": LSY_2025 + " --limit-margin 0.7", "b": LSY_2025 + " --limit-margin 0.8"},
           slow=True),
    Figure("docs/planner.md", "it ends at the cap of {within_limits.iterations:d} rounds",
           LSY_2526, slow=True),
    # --- docs/mpc.md: the experiment ----------------------------------------------------------
    Figure("docs/mpc.md",
           "The flight takes {runs.mpc_drag.sim_time_s:.1f} s, the mean speed is "
           "{runs.mpc_drag.mean_speed_mps:.1f} m/s", EXPERIMENT),
    *(Figure("docs/mpc.md",
             f"| {label} | {{on.runs.{key}.rmse_position_m:.3f}} m | "
             f"{{on.runs.{key}.max_position_error_m:.3f}} m | "
             f"{{off.runs.{key}.rmse_position_m:.3f}} m | "
             f"{{off.runs.{key}.max_position_error_m:.3f}} m |",
             {"on": EXPERIMENT, "off": EXPERIMENT_PAPER}, abs_floor=0.001)
      for label, key in (("LQR, drag compensated", "lqr_drag"),
                         ("MPC, drag compensated", "mpc_drag"),
                         ("LQR, no compensation", "lqr_nodrag"),
                         ("MPC, no compensation", "mpc_nodrag"))),
    Figure("docs/mpc.md", "it is **{findings.lqr_over_mpc_rmse_nodrag:.2f}x** here.",
           EXPERIMENT_PAPER),
    Figure("docs/mpc.md", "(the LQR's error is then {findings.lqr_over_mpc_rmse_nodrag:.2f}x the "
           "MPC's)", EXPERIMENT),
    Figure("docs/mpc.md",
           "it divides the MPC's error by {off_mpc:.0f} and the LQR's by {off_lqr:.0f}. With the "
           "observer, which estimates the drag the command misses, it still divides them by "
           "{on_mpc:.1f} and {on_lqr:.1f}.",
           {"on": EXPERIMENT, "off": EXPERIMENT_PAPER},
           values={f"{k}_{c}": (lambda d, k=k, c=c: d[k]["runs"][f"{c}_nodrag"]["rmse_position_m"]
                                / d[k]["runs"][f"{c}_drag"]["rmse_position_m"])
                   for k in ("on", "off") for c in ("mpc", "lqr")}),
    # --- docs/robust.md: the observer, calm --------------------------------------------------
    *(Figure("docs/robust.md",
             f"| {ctl.upper()} | calm | {label} | 1/1 | {{rmse_position_m:.4f}} |",
             f"simulate --controller {ctl}" + flag, abs_floor=0.001)
      for ctl in ("mpc", "lqr")
      for label, flag in (("off (paper)" if ctl == "mpc" else "off",
                           " --no-disturbance-observer"), ("on", ""))),
    # --- docs/sweeps.md: issue 14's goal sweeps -----------------------------------------------
    *(Figure("docs/sweeps.md",
             f"| {row} | **{{success:.0f}} %** | {lap} | {{frames:d}} hit a gate's frame |", cmd,
             values={"success": lambda d: _pct(d["success_rate"]), "frames": _frames},
             rel=0.03, slow=True)
      for row, lap, cmd in (
          ("the same", "{lap_time_s.mean:.2f} / {lap_time_s.p90:.2f} s", ALPHAPILOT_SWEEP),
          ("crazyflie, the race line at 80 % of the limits through the gate centres, the MPC "
           "at N = 50 and 100 Hz; no wind", "**{lap_time_s.mean:.2f}** / {lap_time_s.p90:.2f} s",
           LSY_SWEEP),
          ("racer, within the limits; 2 m/s wind from a random direction, 1 m/s gusts, 2 cm "
           "noise", "{lap_time_s.mean:.2f} / {lap_time_s.p90:.2f} s", BUILTIN_SWEEP))),
    # --- docs/race.md ----------------------------------------------------------------------------
    Figure("docs/race.md",
           "AlphaPilot {alphapilot.lap_time_s:.2f} s instead of 41.41 s, the TOGT Split-S "
           "{togt.lap_time_s:.2f} s instead of 64.86 s, lsy 2025/26 {lsy.lap_time_s:.2f} s "
           "instead of 27.94 s)",
           {"alphapilot": f"solve {T}alphapilot_2019_final_challenge.json",
            "togt": f"solve {T}uzh_split_s_togt_gates.json --vehicle cpc", "lsy": LSY_2526},
           slow=True),
    Figure("docs/race.md", "of the Split-S task: {lap_time_s:.2f} s in 0.40 s",
           SPLIT_S + " --pieces 1"),
    Figure("docs/race.md", "the within-limits plan's {lap_time_s:.2f} s is {quarter:.2f} s.",
           f"solve {T}bit_fast_fly_n7_loop.json --vehicle cpc",
           values={"quarter": lambda d: 0.75 * d["lap_time_s"]}),
]
