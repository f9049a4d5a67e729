"""Attitude step responses of the inner loops, per axis, for tuning ``default_gains``.

Usage: ``python benchmarks/tune_attitude.py [--vehicle racer|crazyflie|cf2x|cf21B_500]
[--plot FILE.png] [--period N] [--json]``.

From hover (level, yaw 0, 100 m up so the ground never matters), ``run_attitude`` commands a
step of roll +-20 deg, pitch +-20 deg or yaw +-45 deg with the other two angles held at 0 and
the collective thrust at the weight ``m g`` (the paper tuned "by producing step responses of
desired attitudes that oscillated +/- some angle"; each sign is one half of that square wave).
The physics runs at 1 kHz (RK4). For each step the table gives, on the stepped Euler angle
(ZYX: yaw, pitch, roll of ``frames.py``):

* rise time: from 10% to 90% of the step, ms;
* overshoot: largest excursion past the target, % of the step;
* settling time: last time the angle is outside +-2% of the step around the target, ms;
* cross-coupling: largest excursion of the two other angles, deg.

A second table gives the same numbers for body-rate steps (``run_rates``: roll and pitch rate
2 and 8 rad/s, yaw rate 1.5 rad/s), the loop tuned first.

``--period N`` overrides the attitude loop period (physics steps); ``--json`` prints JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from typing import Any

import numpy as np

from trackdesigner.core.vehicle.dynamics import QUAT, RATE, hover_state, pack_vehicle
from trackdesigner.core.vehicle.inner import (
    LOG_SIZE,
    InnerLoopGains,
    default_gains,
    new_inner_state,
    pack_gains,
    run_attitude,
    run_rates,
)
from trackdesigner.core.vehicle.params import Vehicle, get_vehicle

DT_S = 1e-3
DURATION_S = 1.0
RATE_STEPS = (("roll", 0, 2.0), ("roll", 0, 8.0), ("pitch", 1, 2.0), ("yaw", 2, 1.5))
STEPS = (("roll", 0, 20.0), ("roll", 0, -20.0), ("pitch", 1, 20.0), ("pitch", 1, -20.0),
         ("yaw", 2, 45.0), ("yaw", 2, -45.0))


def euler_rpy(q: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) rad of wxyz quaternions of shape (n, 4) -> (n, 3)."""
    w, x, y, z = q.T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - x * z), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


def step_response(vehicle: Vehicle, gains: InnerLoopGains, axis: int, angle_rad: float,
                  duration_s: float = DURATION_S) -> tuple[np.ndarray, np.ndarray]:
    """Times (n + 1,) s and (roll, pitch, yaw) (n + 1, 3) rad of one attitude step."""
    params, g = pack_vehicle(vehicle), pack_gains(gains)
    x = hover_state(vehicle, (0.0, 0.0, 100.0), 0.0)
    ctrl = new_inner_state()
    target = np.zeros(3)
    target[axis] = angle_rad
    n = round(duration_s / DT_S)
    wind, path, log = np.zeros((1, 3)), np.zeros((2, 3)), np.zeros((0, LOG_SIZE))
    quats = np.empty((n + 1, 4))
    quats[0] = x[QUAT:QUAT + 4]
    for i in range(n):
        x = run_attitude(x, ctrl, target[0], target[1], target[2], 0.0, vehicle.weight_n, 1,
                         DT_S, params, g, wind, path, log)
        quats[i + 1] = x[QUAT:QUAT + 4]
    return np.arange(n + 1) * DT_S, euler_rpy(quats)


def rate_step_response(vehicle: Vehicle, gains: InnerLoopGains, axis: int, rate_rad_s: float,
                       duration_s: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """Times (n + 1,) s and body rates (n + 1, 3) rad/s of one body-rate step from hover."""
    params, g = pack_vehicle(vehicle), pack_gains(gains)
    x = hover_state(vehicle, (0.0, 0.0, 100.0), 0.0)
    ctrl, sp = new_inner_state(), np.zeros(3)
    sp[axis] = rate_rad_s
    n = round(duration_s / DT_S)
    rates = np.zeros((n + 1, 3))
    wind, path, log = np.zeros((1, 3)), np.zeros((2, 3)), np.zeros((0, LOG_SIZE))
    for i in range(n):
        x = run_rates(x, ctrl, sp, vehicle.weight_n, 1, DT_S, params, g, wind, path, log)
        rates[i + 1] = x[RATE:RATE + 3]
    return np.arange(n + 1) * DT_S, rates


def metrics(t: np.ndarray, y: np.ndarray, target: float) -> dict[str, float]:
    """Rise time (10-90%), overshoot (% of the step) and 2% settling time of ``y`` (from 0)."""
    s = np.sign(target)
    frac = s * y / abs(target)  # 0 -> 1
    i10 = int(np.argmax(frac >= 0.1))
    i90 = int(np.argmax(frac >= 0.9))
    rise = (t[i90] - t[i10]) if frac.max() >= 0.9 else math.inf
    overshoot = max(0.0, float(frac.max()) - 1.0) * 100.0
    outside = np.nonzero(np.abs(frac - 1.0) > 0.02)[0]
    settle = math.inf if outside.size and outside[-1] == len(t) - 1 else \
        (float(t[outside[-1] + 1]) if outside.size else 0.0)
    return {"rise_ms": rise * 1e3, "overshoot_pct": overshoot, "settle_ms": settle * 1e3}


def evaluate(vehicle: Vehicle, gains: InnerLoopGains, *, rates: bool = False
             ) -> list[dict[str, Any]]:
    """One row per step of ``STEPS`` (or ``RATE_STEPS``): axis, step (deg or rad/s), metrics,
    cross-coupling (deg or rad/s)."""
    rows = []
    for name, axis, size in (RATE_STEPS if rates else STEPS):
        if rates:
            t, y = rate_step_response(vehicle, gains, axis, size)
            target = size
        else:
            t, y = step_response(vehicle, gains, axis, math.radians(size))
            target = math.radians(size)
        row: dict[str, Any] = {"axis": name, "step": size}
        row.update(metrics(t, y[:, axis], target))
        others = [k for k in range(3) if k != axis]
        coupling = float(np.abs(y[:, others]).max())
        row["coupling"] = coupling if rates else math.degrees(coupling)
        row["series"] = (t, y)
        rows.append(row)
    return rows


def _plot(rows: list[dict[str, Any]], path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), sharex=True)
    for k, name in enumerate(("roll", "pitch", "yaw")):
        ax = axes[k]
        for row in rows:
            if row["axis"] != name:
                continue
            t, rpy = row["series"]
            ax.plot(t * 1e3, np.degrees(rpy[:, k]), label=f"{row['step']:+.0f} deg")
            ax.axhline(row["step"], color="k", lw=0.5, ls="--")
        ax.set_title(name)
        ax.set_xlabel("time, ms")
        ax.set_ylabel("angle, deg")
        ax.legend()
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", default="racer",
                    choices=("racer", "crazyflie", "cf2x", "cf21B_500"))
    ap.add_argument("--plot", metavar="FILE.png")
    ap.add_argument("--period", type=int, help="attitude loop period, physics steps")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    vehicle = get_vehicle(args.vehicle)
    gains = default_gains(vehicle)
    if args.period is not None:
        gains = replace(gains, attitude_period_steps=args.period)
    rows = evaluate(vehicle, gains)
    rate_rows = evaluate(vehicle, gains, rates=True)
    if args.json:
        def strip(rs: list[dict[str, Any]]) -> list[dict[str, Any]]:
            return [{k: v for k, v in r.items() if k != "series"} for r in rs]
        print(json.dumps({"vehicle": vehicle.name, "attitude_steps_deg": strip(rows),
                          "rate_steps_rad_s": strip(rate_rows)}, indent=2))
    else:
        print(f"vehicle {vehicle.name}: step responses at {1 / DT_S:.0f} Hz physics, "
              f"attitude loop every {gains.attitude_period_steps} step(s)")
        for title, unit, rs in (("attitude steps", "deg", rows),
                                ("body-rate steps", "rad/s", rate_rows)):
            print(f"\n{title}\n{'axis':<6}{'step ' + unit:>11}{'rise ms':>9}{'overshoot %':>13}"
                  f"{'settle ms':>11}{'coupling ' + unit:>16}")
            for r in rs:
                print(f"{r['axis']:<6}{r['step']:>+11.1f}{r['rise_ms']:>9.1f}"
                      f"{r['overshoot_pct']:>13.2f}{r['settle_ms']:>11.1f}{r['coupling']:>16.3f}")
    if args.plot:
        _plot(rows, args.plot, f"{vehicle.name}: attitude steps (gains: default_gains)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
