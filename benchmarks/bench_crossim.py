"""Cross-simulator check (issue 24): our simulator against lsy's crazyflow on the cf21B_500.

Usage: ``python benchmarks/bench_crossim.py [--quick] [--json] [--axis x|z|both|none]
[--attitude] [--track TRACK.json ...] [--timing limits|race ...]``.

Needs crazyflow (``pip install -e .[crazyflow]``, best in a venv of its own: it pulls JAX and
MuJoCo); run with this package importable, e.g. ``PYTHONPATH=. /work/venv-crazyflow/bin/python
benchmarks/bench_crossim.py``. Without crazyflow it prints our half and says crazyflow is
missing (exit 1).

**Hover-to-hover 1 m step, like for like.** Both simulators fly the same command through the
same kind of interface: a raw position setpoint at 50 Hz (the cf21B_500's ``command_rate_hz``,
lsy_drone_racing's state interface), velocity, acceleration and yaw zero, jumping by 1 m along
x (or z) after a settled hover at 1 m. crazyflow 0.4.0 takes it through its state interface
(``Control.state``: the firmware's Mellinger position controller, then its attitude loop at
500 Hz, first-principles physics at 500 Hz, as lsy_drone_racing's level 2 configures it); ours
through the LQR at 50 Hz (its disturbance observer on, our defaults) and our inner loops (body
rate at 1 kHz, attitude at 500 Hz) on our physics at 1 kHz, once with its disturbance
observer (our default) and once without. Each simulator thus flies with its own position
controller: the figures compare vehicle-plus-stock-loop, not the physics alone. To compare the
plants, the same step is also flown by *our* LQR on crazyflow (through its attitude interface,
:func:`crazyflow_step_lqr`): then only the physics and the attitude loop differ. Printed: rise
time (10-90 %), overshoot, settling time (into +-5 % of the step for good), the final error and
the largest excursion off the step's axis.

**Attitude steps** (``--attitude``): from hover, roll and pitch steps of 10 and 30 deg and a
yaw step of 20 deg at the hover thrust, through our inner loops (:func:`our_attitude_step`,
the cf21B_500's gains: crazyflow's Mellinger attitude loop mapped onto our cascade,
``inner._mellinger_equivalent``) and crazyflow's attitude interface
(:func:`crazyflow_attitude_step`): rise time (10-90 %), overshoot, 5 % settling.

**A planned trajectory** (``--track``): planned for the cf21B_500 at each ``--timing``, flown
in ours (the LQR at 50 Hz, with and without its disturbance observer) and in crazyflow through
its state interface (position, velocity, acceleration and yaw of the plan at 50 Hz, as
lsy_drone_racing's state controller sends them), from rest at the track's start; the paths
are judged by our referee (gates, the first contact with a frame, a pole, the ground or the
arena's walls), with the RMS and largest distance to the plan over its duration.

crazyflow's half is not run in CI (the test venv has no crazyflow); ``our_step`` and
``step_metrics`` are tested there (tests/test_bench_crossim_smoke.py).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, replace

if "scipy" not in sys.modules:  # crazyflow refuses to load unless scipy came up in this mode
    os.environ.setdefault("SCIPY_ARRAY_API", "1")

import numpy as np

from trackdesigner.core.control.lqr import LQRController
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.sim.simulation import SimConfig, Simulation
from trackdesigner.core.track.model import Gate, StartPose, Track
from trackdesigner.core.vehicle.inner import acceleration_lag_s
from trackdesigner.core.vehicle.params import Vehicle, get_vehicle

CRAZYFLOW_PARAMS = ("utiasDSL/crazyflow 0.4.0, crazyflow/control/mellinger/params.toml "
                    "[cf21B_500.core]")
STATE_THRUST_GAIN = 132000.0 * (4 * 0.2) / 65535.0 * 0.0393 / 0.0434
"""crazyflow's state interface (the firmware's Mellinger position controller) turns an
acceleration command ``a`` into the collective thrust ``STATE_THRUST_GAIN m (a + g e_z)`` on the
cf21B_500 (m = 0.0434 kg, params.toml of crazyflow/dynamics): it computes the force with a
0.0393 kg mass model, then maps it to PWM with ``mass_thrust`` = 132000 and back to newtons
with ``thrust_max`` 4 x 0.2 N over ``pwm_max`` 65535 (``CRAZYFLOW_PARAMS``): 1.459. Flown raw,
its drone hovers 8 cm above the setpoint and overshoots every acceleration by half. Our
adapter (:func:`crazyflow_fly`, ``calibrated``) sends ``(a + g e_z) / gain - g e_z`` instead,
as a team racing through that interface calibrates its feedforward, and reads the plan's
acceleration ahead by the vehicle's acceleration lag (``acceleration_lag_s``, 0.128 s: the
Mellinger attitude loop's slowest pole), as our MPC does (``MPCConfig.lag_compensation``);
both the calibrated and the raw interface are flown."""
HOVER_M = (0.0, 0.0, 1.0)
"""Where both simulators hover before the step, world m."""
STEP_M = 1.0
SETTLE_BAND = 0.05
"""Settling: the response stays within this fraction of the step around the target."""
CRAZYFLOW_VERSION = "0.4.0"
AXES = {"x": 0, "z": 2}


@dataclass(frozen=True)
class StepMetrics:
    """A step response's figures; times from the step command, s."""

    rise_s: float | None
    """10 % to 90 % of the step (None: never reached 90 %)."""
    overshoot_pct: float
    """Largest excursion beyond the target, % of the step (0 if none)."""
    settling_s: float | None
    """From the command until the response stays within SETTLE_BAND of the step (None: not
    within the record)."""
    final_error_m: float
    """Target minus the last recorded position, m."""


def step_metrics(t: FloatArray, y: FloatArray, y0: float, y1: float,
                 band: float = SETTLE_BAND) -> StepMetrics:
    """Figures of a step from ``y0`` to ``y1`` recorded as ``y`` at times ``t`` (s, from the
    step command at 0; both shape (N,)); the crossings are interpolated between samples."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    step = y1 - y0
    if step == 0:
        raise ValueError("the step must be non-zero")
    frac = (y - y0) / step

    def first_crossing(level: float) -> float | None:
        idx = np.flatnonzero(frac >= level)
        if idx.size == 0:
            return None
        i = int(idx[0])
        if i == 0:
            return float(t[0])
        f0, f1 = frac[i - 1], frac[i]
        return float(t[i - 1] + (level - f0) / (f1 - f0) * (t[i] - t[i - 1]))

    t10, t90 = first_crossing(0.1), first_crossing(0.9)
    rise = None if t10 is None or t90 is None else t90 - t10
    overshoot = max(0.0, float(np.max(frac)) - 1.0) * 100.0
    outside = np.flatnonzero(np.abs(frac - 1.0) > band)
    if outside.size == 0:
        settling: float | None = float(t[0])
    elif outside[-1] == t.size - 1:
        settling = None
    else:
        settling = float(t[outside[-1] + 1])
    return StepMetrics(rise, overshoot, settling, float(y1 - y[-1]))


def _hover_track(axis: int, step_m: float) -> Track:
    """A start pose at the hover point and one far gate (never reached): the referee's box
    holds the step."""
    far = np.array(HOVER_M) + 4.0 * np.eye(3)[0] + step_m * np.eye(3)[axis]
    return Track("step", (Gate(tuple(float(c) for c in far)),),
                 start=StartPose(HOVER_M, 0.0))


def _hover_trajectory(duration_s: float) -> Trajectory:
    """Hold the hover point for ``duration_s`` (one constant quintic segment)."""
    coeffs = np.zeros((1, 3, 6))
    coeffs[0, :, 0] = HOVER_M
    return Trajectory(np.array([duration_s]), coeffs, np.array([duration_s]))


def our_step(vehicle: Vehicle, axis: int = 0, step_m: float = STEP_M, hover_s: float = 1.0,
             after_s: float = 5.0, *, disturbance_observer: bool = True
             ) -> tuple[FloatArray, FloatArray]:
    """Our simulator's response to a raw position step: hover at ``HOVER_M`` for ``hover_s``,
    then the LQR's position reference jumps by ``step_m`` along world ``axis`` (0 x, 2 z),
    velocity and acceleration zero (at the vehicle's ``command_rate_hz``, 50 Hz if not
    declared), the LQR's disturbance observer on (our default) or off. Returns times from the
    step command (s, shape (N,)) and positions (N, 3), m, one per physics step from the
    command on."""
    rate = vehicle.command_rate_hz or 50.0
    lqr = LQRController(vehicle, rate_hz=rate, disturbance_observer=disturbance_observer)
    total = hover_s + after_s
    sim = Simulation(_hover_track(axis, step_m), _hover_trajectory(total), vehicle, lqr,
                     SimConfig(duration_s=total, extra_time_s=0.0, log=False))
    rows = sim.outer_times_s.size
    p, v, a, psi, rate_ref = sim.reference_rows(0, rows)
    p = np.tile(np.array(HOVER_M), (rows, 1))
    k_step = round(hover_s * rate)
    p[k_step:, axis] += step_m
    sim.set_reference(p, np.zeros_like(v), np.zeros_like(a), np.zeros_like(psi),
                      np.zeros_like(rate_ref))
    sim.run()
    n = sim.k * sim.n_inner + 1
    t = np.arange(n) * sim.config.physics_dt_s - k_step / rate
    keep = t >= 0.0
    return t[keep], sim.path[:n][keep].copy()


def crazyflow_step(axis: int = 0, step_m: float = STEP_M, hover_s: float = 10.0,
                   after_s: float = 5.0) -> tuple[FloatArray, FloatArray]:
    """crazyflow's response to the same step through its state interface (cf21B_500, physics
    and attitude loop at 500 Hz, setpoints at 50 Hz): a take-off to ``HOVER_M`` held for
    ``hover_s`` (its position controller's integral settles slowly: it flies with a 0.0393 kg
    mass model against the 0.0434 kg plant), then the step. Returns times from the step
    command (s) and positions (N, 3), one per physics step from the command on."""
    import crazyflow  # noqa: F401  (sets SCIPY_ARRAY_API before scipy loads)
    from crazyflow.control import Control
    from crazyflow.drones import Drone
    from crazyflow.sim import Sim

    freq, rate = 500, 50
    sim = Sim(drone=Drone.cf21B_500, control=Control.state, freq=freq, state_freq=rate,
              attitude_freq=500, device="cpu")
    sim.reset()
    cmd = np.zeros((1, 1, 16))
    cmd[..., 0:3] = HOVER_M
    cmd[..., 12] = 1.0  # quaternion xyzw: level, yaw 0
    per = freq // rate
    for _ in range(round(hover_s * rate)):
        sim.state_control(cmd)
        sim.step(per)
    cmd[..., axis] += step_m
    times, pos = [0.0], [np.asarray(sim.data.states.pos)[0, 0].copy()]
    for k in range(round(after_s * freq)):
        if k % per == 0:
            sim.state_control(cmd)
        sim.step(1)
        times.append((k + 1) / freq)
        pos.append(np.asarray(sim.data.states.pos)[0, 0].copy())
    return np.array(times), np.array(pos)


def crazyflow_step_lqr(vehicle: Vehicle, axis: int = 0, step_m: float = STEP_M,
                       hover_s: float = 2.0, after_s: float = 5.0, *,
                       disturbance_observer: bool = True) -> tuple[FloatArray, FloatArray]:
    """The same step with *our* outer loop on crazyflow: our LQR at 50 Hz on crazyflow's
    state, its acceleration command turned into crazyflow's attitude interface (roll, pitch,
    yaw, collective thrust) every 500 Hz physics step the way our inner loop does (thrust
    ``m (a + g e_z)`` on the current body z, clipped to the rotors' range; the attitude whose
    z axis is ``a + g e_z`` at the reference yaw; its tilt first bounded as our inner loop
    bounds it, ``setpoint_tilt_limit_rad``), crazyflow's Mellinger attitude loop and
    physics below. Only the plant and the attitude loop differ from :func:`our_step`. Starts
    at hover (rotors at the hover speed). Returns times from the step (s) and positions."""
    import crazyflow  # noqa: F401
    import jax.numpy as jnp
    from crazyflow.control import Control
    from crazyflow.drones import Drone
    from crazyflow.sim import Sim
    from scipy.spatial.transform import Rotation

    from trackdesigner.core.vehicle.dynamics import setpoint_tilt_limit_rad
    from trackdesigner.core.vehicle.flatness import limit_tilt_into
    from trackdesigner.core.vehicle.params import GRAVITY_MPS2

    freq, rate = 500, round(vehicle.command_rate_hz or 50.0)
    per = freq // rate
    sim = Sim(drone=Drone.cf21B_500, control=Control.attitude, freq=freq, attitude_freq=500,
              device="cpu")
    sim.reset()
    st = sim.data.states
    hover_rpm = 15899.876687344424  # cf21B_500's thrust curve at m g / 4 (params.py)
    sim.data = sim.data.replace(states=st.replace(
        pos=jnp.asarray(HOVER_M, dtype=st.pos.dtype)[None, None],
        rotor_vel=jnp.full_like(st.rotor_vel, hover_rpm)))
    lqr = LQRController(vehicle, rate_hz=rate, disturbance_observer=disturbance_observer)
    lqr.reset()
    target = np.array(HOVER_M)
    zero = np.zeros(3)
    tmin, tmax = vehicle.min_thrust_n, vehicle.max_thrust_n
    tilt_sp = setpoint_tilt_limit_rad(vehicle)
    n_hover, n = round(hover_s * freq), round((hover_s + after_s) * freq)
    times, pos = [], []
    accel = zero
    for k in range(n):
        if k == n_hover:
            target[axis] += step_m
        p = np.asarray(sim.data.states.pos)[0, 0].astype(float)
        q = np.asarray(sim.data.states.quat)[0, 0].astype(float)  # xyzw
        rot = Rotation.from_quat(q)
        if k % per == 0:
            v = np.asarray(sim.data.states.vel)[0, 0].astype(float)
            yaw = float(rot.as_euler("xyz")[2])
            state = np.array([*p, *v, yaw])
            accel = lqr.command(state, target, zero, zero, 0.0, 0.0, zero)[:3].copy()
        body_z = rot.as_matrix()[:, 2]
        # the thrust direction bounded as our inner loop bounds it (the setpoint's share of
        # the declared tilt limit): the same controller on both plants
        bounded = accel.copy()
        limit_tilt_into(bounded, zero, tilt_sp, body_z.copy(), np.zeros(3))
        f = bounded + np.array([0.0, 0.0, GRAVITY_MPS2])
        thrust = float(np.clip(vehicle.mass_kg * f @ body_z, tmin, tmax))
        z_des = f / np.linalg.norm(f)
        y_des = np.cross(z_des, [1.0, 0.0, 0.0])
        y_des /= np.linalg.norm(y_des)
        x_des = np.cross(y_des, z_des)
        rpy = Rotation.from_matrix(np.column_stack([x_des, y_des, z_des])).as_euler("xyz")
        sim.attitude_control(np.array([[[*rpy, thrust]]]))
        sim.step(1)
        if k + 1 >= n_hover:
            times.append((k + 1 - n_hover) / freq)
            pos.append(np.asarray(sim.data.states.pos)[0, 0].copy())
    return np.array(times), np.array(pos)


ATTITUDE_STEPS = (("roll", 0, 10.0), ("roll", 0, 30.0), ("pitch", 1, 10.0), ("pitch", 1, 30.0),
                  ("yaw", 2, 20.0))
"""(name, body axis, step in deg) of the attitude comparison."""


def _euler_xyz(q_wxyz: FloatArray) -> FloatArray:
    """(roll, pitch, yaw) rad, shape (N, 3), of unit quaternions (N, 4) wxyz (ZYX Euler, the
    same angles as scipy's extrinsic "xyz")."""
    w, x, y, z = np.asarray(q_wxyz, dtype=float).T
    return np.stack([np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
                     np.arcsin(np.clip(2 * (w * y - x * z), -1.0, 1.0)),
                     np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))], axis=1)


def our_attitude_step(vehicle: Vehicle, axis: int, angle_rad: float, duration_s: float = 0.8
                      ) -> tuple[FloatArray, FloatArray]:
    """Our inner loops (default gains, attitude at the vehicle's rate, physics at 1 kHz) from
    hover 100 m up: the Euler attitude setpoint steps by ``angle_rad`` about ``axis`` (0 roll,
    1 pitch, 2 yaw) at the hover thrust (``tune_attitude.step_response``). Returns times (N,)
    s and (roll, pitch, yaw) (N, 3)."""
    from trackdesigner.core.vehicle.inner import default_gains

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from tune_attitude import DT_S, step_response  # benchmarks/tune_attitude.py

    period = max(1, round(1.0 / ((vehicle.attitude_rate_hz or 500.0) * DT_S)))
    gains = replace(default_gains(vehicle), attitude_period_steps=period)
    return step_response(vehicle, gains, axis, angle_rad, duration_s)


def crazyflow_attitude_step(vehicle: Vehicle, axis: int, angle_rad: float,
                            duration_s: float = 0.8) -> tuple[FloatArray, FloatArray]:
    """The same step through crazyflow's attitude interface (cf21B_500, Mellinger attitude
    loop and physics at 500 Hz), from hover (rotors at the hover speed) with the thrust
    ``m g``. Returns times (N,) s and (roll, pitch, yaw) (N, 3) rad."""
    import crazyflow  # noqa: F401
    import jax.numpy as jnp
    from crazyflow.control import Control
    from crazyflow.drones import Drone
    from crazyflow.sim import Sim

    freq = 500
    sim = Sim(drone=Drone.cf21B_500, control=Control.attitude, freq=freq, attitude_freq=500,
              device="cpu")
    sim.reset()
    st = sim.data.states
    sim.data = sim.data.replace(states=st.replace(
        pos=jnp.asarray((0.0, 0.0, 100.0), dtype=st.pos.dtype)[None, None],
        rotor_vel=jnp.full_like(st.rotor_vel, 15899.876687344424)))  # hover rpm (params.py)
    cmd = np.zeros((1, 1, 4))
    cmd[0, 0, axis], cmd[0, 0, 3] = angle_rad, vehicle.weight_n
    times, quats = [0.0], [np.array([1.0, 0.0, 0.0, 0.0])]
    for k in range(round(duration_s * freq)):
        sim.attitude_control(cmd)
        sim.step(1)
        q = np.asarray(sim.data.states.quat)[0, 0].astype(float)  # xyzw
        times.append((k + 1) / freq)
        quats.append(np.array([q[3], q[0], q[1], q[2]]))
    return np.array(times), _euler_xyz(np.array(quats))


def attitude_case(t: FloatArray, rpy: FloatArray, axis: int, angle_rad: float
                  ) -> dict[str, object]:
    """Rise, overshoot and 5 % settling of one attitude step (from 0 to ``angle_rad``)."""
    m = step_metrics(t, rpy[:, axis], 0.0, angle_rad)
    return {"rise_s": m.rise_s, "overshoot_pct": m.overshoot_pct, "settling_s": m.settling_s}


def attitude_comparison(vehicle: Vehicle, have_cf: bool) -> list[dict[str, object]]:
    """One row per ``ATTITUDE_STEPS``: ours and (with crazyflow) crazyflow's figures."""
    rows: list[dict[str, object]] = []
    for name, axis, deg in ATTITUDE_STEPS:
        ang = float(np.radians(deg))
        row: dict[str, object] = {"axis": name, "step_deg": deg,
                                  "ours": attitude_case(*our_attitude_step(vehicle, axis, ang),
                                                        axis, ang)}
        if have_cf:
            row["crazyflow"] = attitude_case(*crazyflow_attitude_step(vehicle, axis, ang),
                                             axis, ang)
        rows.append(row)
    return rows


def crazyflow_fly(track: Track, traj: Trajectory, extra_s: float = 2.0, *,
                  ff_scale: float = 1.0, lead_s: float = 0.0, with_quat: bool = False
                  ) -> tuple[FloatArray, ...]:
    """Fly ``traj`` in crazyflow through its state interface, as lsy_drone_racing's state
    controller does: the reference position, velocity, acceleration and yaw sampled at 50 Hz
    (held at the end), from rest at the track's start. Returns times (s) and positions (N, 3),
    one per 500 Hz physics step, the start first (and, ``with_quat``, the attitudes (N, 4)
    wxyz). ``ff_scale`` multiplies the specific force ``a + g e_z`` sent as the acceleration
    (``1 / STATE_THRUST_GAIN``: our adapter's calibration); ``lead_s`` samples the plan's
    acceleration that much ahead (the position and velocity at the time)."""
    import crazyflow  # noqa: F401
    import jax.numpy as jnp
    from crazyflow.control import Control
    from crazyflow.drones import Drone
    from crazyflow.sim import Sim

    from trackdesigner.core.sim.simulation import ReferenceSampler
    from trackdesigner.core.track.model import effective_start

    freq, rate = 500, 50
    per = freq // rate
    sim = Sim(drone=Drone.cf21B_500, control=Control.state, freq=freq, state_freq=rate,
              attitude_freq=500, device="cpu")
    sim.reset()
    start = np.array(effective_start(track).position, dtype=float)
    pos0 = jnp.asarray(start, dtype=sim.data.states.pos.dtype)[None, None]
    sim.data = sim.data.replace(states=sim.data.states.replace(pos=pos0))
    sampler = ReferenceSampler(traj)
    n = round((traj.duration_s + extra_s) * freq)
    cmd = np.zeros((1, 1, 16))
    times, pos = [0.0], [start.copy()]
    quats = [np.array([1.0, 0.0, 0.0, 0.0])]
    for k in range(n):
        if k % per == 0:
            p, v, _, psi, _ = sampler.sample(k / freq)
            a = sampler.sample(min(k / freq + lead_s, traj.duration_s))[2]
            a_cmd = ff_scale * (a[0] + np.array([0.0, 0.0, 9.81])) - np.array([0.0, 0.0, 9.81])
            cmd[0, 0, 0:3], cmd[0, 0, 3:6], cmd[0, 0, 6:9] = p[0], v[0], a_cmd
            half = 0.5 * float(psi[0])
            cmd[0, 0, 9:13] = (0.0, 0.0, np.sin(half), np.cos(half))  # xyzw
            sim.state_control(cmd)
        sim.step(1)
        times.append((k + 1) / freq)
        pos.append(np.asarray(sim.data.states.pos)[0, 0].copy())
        if with_quat:
            x, y, z, w = np.asarray(sim.data.states.quat)[0, 0].astype(float)
            quats.append(np.array([w, x, y, z]))
    if with_quat:
        return np.array(times), np.array(pos), np.array(quats)
    return np.array(times), np.array(pos)


def judge(track: Track, traj: Trajectory, times: FloatArray, pos: FloatArray,
          race: object) -> dict[str, object]:
    """Our referee on a recorded path (gates, first crash) and the tracking error against
    ``traj`` over the plan's duration."""
    from trackdesigner.core.sim.referee import RaceConfig, Referee
    from trackdesigner.core.sim.simulation import ReferenceSampler

    assert isinstance(race, RaceConfig)
    ref = Referee(track, race)
    ref.update(pos, times)
    p_ref = ReferenceSampler(traj).sample(times)[0]
    inside = times <= traj.duration_s
    err = np.linalg.norm(pos - p_ref, axis=1)[inside]
    return {"gates_passed": ref.gates_passed, "gates_total": ref.gates_total,
            "finished": ref.finished, "crash": ref.crash_detail,
            "crash_time_s": ref.crash_time_s,
            "lap_s": ref.passage_times_s[-1] if ref.finished else None,
            "rmse_m": float(np.sqrt(np.mean(err**2))), "max_error_m": float(err.max())}


CORPUS = ("lsy_drone_racing_2025_26", "lsy_drone_racing_2025_summer", "iros2022_safe_control_gym")
"""The Crazyflie courses of the corpus (trackdesigner/data/tracks), flown by ``--corpus``."""
FLOWN = ("ours", "crazyflow", "crazyflow_raw")
"""The flights of a plan: ours (``simulate``'s defaults), crazyflow's state interface with our
adapter's calibrated feedforward, and raw."""


def corpus_paths() -> list[str]:
    """The files of ``CORPUS``."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "trackdesigner" / "data" / "tracks"
    return [str(root / f"{name}.json") for name in CORPUS]


def simulate_spec(track_path: str, timing: str) -> object:
    """The FlightSpec ``trackdesigner simulate TRACK --vehicle cf21B_500`` flies (``--race``
    for the race timing): its own parser, so the figures are the command's defaults (the MPC
    at RACE_MPC for a race line, the LQR otherwise)."""
    from trackdesigner.cli import build_parser
    from trackdesigner.cli.commands import simulate_controller
    from trackdesigner.cli.options import flight_spec

    argv = ["simulate", track_path, "--vehicle", "cf21B_500"] + (
        ["--race"] if timing == "race" else [])
    args = build_parser().parse_args(argv)
    return flight_spec(args, simulate_controller(args))


def _max_tilt_deg(times: FloatArray, quats_wxyz: FloatArray) -> float:
    """The largest angle between body z and world z, deg, over unit quaternions (N, 4)."""
    _w, x, y, _z = np.asarray(quats_wxyz, dtype=float).T
    cos_tilt = np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0)
    return float(np.degrees(np.arccos(cos_tilt)).max()) if times.size else 0.0


def plan_case(track_path: str, timing: str) -> dict[str, object]:
    """Plan ``track_path`` for the cf21B_500 (``timing``: the CLI's default ``limits`` or
    ``race``) as ``simulate`` does, fly it in ours at ``simulate``'s defaults and in
    crazyflow's state interface (calibrated and raw); every path judged by our referee with
    the same drone radius and gate frames."""
    from trackdesigner.app.flight import FlightSpec, new_simulation, plan_flight, sim_config
    from trackdesigner.io.files import load_track

    track = load_track(track_path)
    spec = simulate_spec(track_path, timing)
    assert isinstance(spec, FlightSpec)
    t0 = time.perf_counter()
    plan = plan_flight(track, spec)
    plan_s = time.perf_counter() - t0
    race = sim_config(spec, plan.vehicle).race
    out: dict[str, object] = {"track": track.name, "file": os.path.basename(track_path),
                              "timing": timing, "controller": spec.controller,
                              "planning_s": plan_s,
                              "plan_s": float(plan.trajectory.duration_s),
                              "plan_lap_s": float(plan.trajectory.gate_times_s[-1])}
    sim = new_simulation(plan)
    metrics = sim.run().metrics
    m = sim.k * sim.n_inner + 1
    ours = judge(track, plan.trajectory, np.arange(m) * sim.config.physics_dt_s, sim.path[:m],
                 race)
    ours["max_tilt_deg"] = float(metrics["max_tilt_deg"])  # type: ignore[arg-type]
    ours["rotor_saturated_fraction"] = metrics.get("rotor_saturated_fraction")
    out["ours"] = ours
    for name, gain in (("crazyflow", STATE_THRUST_GAIN), ("crazyflow_raw", 1.0)):
        lead = acceleration_lag_s(plan.vehicle)[0] if gain != 1.0 else 0.0
        t, p, q = crazyflow_fly(track, plan.trajectory, ff_scale=1.0 / gain, lead_s=lead,
                                with_quat=True)
        res = judge(track, plan.trajectory, t, p, race)
        res["max_tilt_deg"] = _max_tilt_deg(t, q)
        out[name] = res
    lap_ours, lap_cf = ours["lap_s"], out["crazyflow"]["lap_s"]  # type: ignore[index]
    out["lap_diff_pct"] = (100.0 * (lap_ours - lap_cf) / lap_cf
                           if isinstance(lap_ours, float) and isinstance(lap_cf, float) else None)
    return out


def step_case(t: FloatArray, pos: FloatArray, axis: int) -> dict[str, object]:
    """The figures of one recorded step (from its first sample to the target 1 m on)."""
    y0 = float(pos[0, axis])
    m = step_metrics(t, pos[:, axis], y0, y0 + STEP_M)
    other = [i for i in range(3) if i != axis]
    return {"rise_s": m.rise_s, "overshoot_pct": m.overshoot_pct, "settling_s": m.settling_s,
            "final_error_m": m.final_error_m,
            "cross_axis_peak_m": float(np.max(np.abs(pos[:, other] - pos[0, other])))}


COMPARISONS = (
    ("ours", "crazyflow", "ours against crazyflow's own state controller"),
    ("ours_no_observer", "crazyflow", "ours (no DOB) against crazyflow's own state controller"),
    ("ours", "crazyflow_our_lqr", "the same LQR on both plants"),
    ("ours_no_observer", "crazyflow_our_lqr_no_observer", "the same LQR (no DOB) on both plants"),
)
"""(ours, theirs, label): the step figures compared, ``(ours - theirs) / |theirs|``."""


def step_differences(case: dict[str, object]) -> dict[str, dict[str, float | None]]:
    """Relative differences (%) of rise time and overshoot for each of ``COMPARISONS`` whose
    two cases ``case`` holds; None where a figure is missing or the reference is zero."""
    out: dict[str, dict[str, float | None]] = {}
    for mine, theirs, label in COMPARISONS:
        a_case, b_case = case.get(mine), case.get(theirs)
        if not isinstance(a_case, dict) or not isinstance(b_case, dict):
            continue
        row: dict[str, float | None] = {}
        for key in ("rise_s", "overshoot_pct"):
            a, b = a_case.get(key), b_case.get(key)
            if isinstance(a, float) and isinstance(b, float) and b != 0:
                row[key] = (a - b) / abs(b) * 100.0
            else:
                row[key] = None
        out[label] = row
    return out


def _fmt(x: object, unit: str = "") -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.3f}{unit}"
    return str(x)


def _crazyflow_available() -> bool:
    """crazyflow imports (its import prints JAX back-end notes on stdout: kept off ours, so
    that ``--json`` prints one JSON object)."""
    import contextlib
    import io

    try:
        with contextlib.redirect_stdout(io.StringIO()):
            import crazyflow  # noqa: F401
    except ImportError:
        return False
    return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter hover before the step")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--axis", choices=("x", "z", "both", "none"), default="both")
    ap.add_argument("--attitude", action="store_true",
                    help="also compare roll, pitch and yaw steps of the attitude loops")
    ap.add_argument("--track", action="append", default=[], metavar="TRACK",
                    help="also plan this track for the cf21B_500 and fly it in both "
                         "(repeatable; needs crazyflow)")
    ap.add_argument("--timing", choices=("limits", "race"), action="append",
                    help="the plans' timing (repeatable; default limits, with --corpus race)")
    ap.add_argument("--corpus", action="store_true",
                    help="also fly the race line of every Crazyflie course of the corpus "
                         "(lsy 2025/26, lsy summer 2025, IROS 2022)")
    args = ap.parse_args(argv)
    if args.corpus:
        args.track = [*args.track, *corpus_paths()]
        args.timing = args.timing or ["race"]
    vehicle = get_vehicle("cf21B_500")
    axes = {"both": ["x", "z"], "none": []}.get(args.axis, [args.axis])
    have_cf = _crazyflow_available()
    results: dict[str, dict[str, object]] = {}
    for name in axes:
        axis = AXES[name]
        t0 = time.perf_counter()
        ours = step_case(*our_step(vehicle, axis), axis)
        ours["wall_s"] = time.perf_counter() - t0
        case: dict[str, object] = {"ours": ours, "ours_no_observer": step_case(
            *our_step(vehicle, axis, disturbance_observer=False), axis)}
        if have_cf:
            t0 = time.perf_counter()
            theirs = step_case(*crazyflow_step(axis, hover_s=5.0 if args.quick else 10.0), axis)
            theirs["wall_s"] = time.perf_counter() - t0
            case["crazyflow"] = theirs
            case["crazyflow_our_lqr"] = step_case(*crazyflow_step_lqr(vehicle, axis), axis)
            case["crazyflow_our_lqr_no_observer"] = step_case(
                *crazyflow_step_lqr(vehicle, axis, disturbance_observer=False), axis)
            case["diff_pct"] = step_differences(case)
        results[name] = case
    attitude = attitude_comparison(vehicle, have_cf) if args.attitude else []
    flights = [plan_case(path, timing) for path in args.track
               for timing in (args.timing or ["limits"])] if have_cf else []
    out = {"vehicle": vehicle.name, "step_m": STEP_M, "hover_m": HOVER_M,
           "command_rate_hz": vehicle.command_rate_hz,
           "crazyflow": CRAZYFLOW_VERSION if have_cf else None, "steps": results,
           "flights": flights}
    if args.attitude:
        out["attitude_steps"] = attitude
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"cf21B_500, hover-to-hover {STEP_M:.0f} m step, raw position setpoint at "
              f"{vehicle.command_rate_hz:.0f} Hz (settling: within {SETTLE_BAND:.0%})")
        print(f"{'axis':5}{'simulator':22}{'rise 10-90':>12}{'overshoot':>11}{'settling':>10}"
              f"{'final err':>11}{'cross-axis':>12}")
        for name, case in results.items():
            for sim_name, label in (("ours", "ours (LQR 50 Hz)"),
                                    ("ours_no_observer", "ours (LQR, no DOB)"),
                                    ("crazyflow", f"crazyflow {CRAZYFLOW_VERSION}"),
                                    ("crazyflow_our_lqr", "crazyflow, our LQR"),
                                    ("crazyflow_our_lqr_no_observer", "crazyflow, LQR no DOB")):
                r = case.get(sim_name)
                if not isinstance(r, dict):
                    continue
                print(f"{name:5}{label:22}{_fmt(r['rise_s'], ' s'):>12}"
                      f"{_fmt(r['overshoot_pct'], ' %'):>11}{_fmt(r['settling_s'], ' s'):>10}"
                      f"{_fmt(r['final_error_m'], ' m'):>11}"
                      f"{_fmt(r['cross_axis_peak_m'], ' m'):>12}")
            diffs = case.get("diff_pct", {})
            assert isinstance(diffs, dict)
            for label, d in diffs.items():
                print(f"{'':5}{label}: rise {_fmt(d['rise_s'], ' %')}, overshoot "
                      f"{_fmt(d['overshoot_pct'], ' %')}")
        if attitude:
            print(f"attitude steps from hover at the hover thrust (settling: within "
                  f"{SETTLE_BAND:.0%})")
        for row in attitude:
            for sim_name in ("ours", "crazyflow"):
                r = row.get(sim_name)
                if isinstance(r, dict):
                    print(f"{row['axis']:6}{row['step_deg']:5.0f} deg {sim_name:10}"
                          f"{_fmt(r['rise_s'], ' s'):>10}{_fmt(r['overshoot_pct'], ' %'):>10}"
                          f"{_fmt(r['settling_s'], ' s'):>10}")
        labels = {"ours": "ours (simulate)", "crazyflow": "crazyflow",
                  "crazyflow_raw": "crazyflow, raw ff"}
        for f in flights:
            print(f"{f['file']} ({f['timing']}, planned lap {f['plan_lap_s']:.2f} s, "
                  f"planning {f['planning_s']:.1f} s, ours flown by {f['controller']}; lap "
                  f"ours against crazyflow {_fmt(f['lap_diff_pct'], ' %')}):")
            for sim_name in FLOWN:
                r = f[sim_name]
                assert isinstance(r, dict)
                print(f"  {labels[sim_name]:18} gates {r['gates_passed']}/{r['gates_total']}, "
                      f"lap {_fmt(r['lap_s'], ' s')}, RMSE {r['rmse_m']:.3f} m, max error "
                      f"{r['max_error_m']:.3f} m, tilt {r['max_tilt_deg']:.1f} deg, contact: "
                      f"{r['crash'] or 'none'}")
    if not have_cf:
        print("crazyflow is not installed (pip install -e .[crazyflow]): only our half ran",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
