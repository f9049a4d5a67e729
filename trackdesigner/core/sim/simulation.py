"""The closed-loop simulation: outer controller (flat model) -> flatness map -> attitude loop
-> 1 kHz body-rate loop -> rotor dynamics -> rigid body, refereed by the race logic.

``Simulation`` advances one outer-loop period per :meth:`Simulation.step` (the designer's live
flight calls it in real time); :func:`simulate` runs a whole flight and returns a
:class:`SimResult` with the log and the metrics. Nothing here reads files, prints or owns a
thread; randomness comes only from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from trackdesigner.core.control.base import ControlOutput, Horizon, OuterController, Reference
from trackdesigner.core.control.ilc import ILCConfig, LapLearner, lap_windows_s
from trackdesigner.core.control.lqr import LQRController, lqr_law
from trackdesigner.core.errors import InvalidOptionError, InvalidTrackError
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.sim.disturbances import NoiseConfig, StateNoise, Wind, WindConfig
from trackdesigner.core.sim.referee import CrashReason, RaceConfig, Referee, advance_referee
from trackdesigner.core.track.model import Track, effective_start
from trackdesigner.core.vehicle import dynamics as dyn
from trackdesigner.core.vehicle.inner import (
    LOG_COLUMNS,
    LOG_SATURATED,
    MODE_ACCEL,
    InnerLoopGains,
    default_gains,
    new_inner_state,
    pack_gains,
    run_inner,
    run_steps,
)
from trackdesigner.core.vehicle.params import GRAVITY_MPS2, Vehicle

TILT_LIMIT_TOLERANCE_DEG = 1.0
"""A flight whose tilt exceeds the vehicle's declared limit by more than this is reported."""
GROUND_START_M = 0.05  # a start pose at or below this height rests on the ground
BATCH_PERIODS = 25  # the compiled LQR path runs this many outer periods per call
_NO_POSITIONS = np.zeros((0, 3))  # the LQR predicts nothing (shared, never written)


def _secant(a: FloatArray, dt_s: float) -> FloatArray:
    """``(a[k+1] - a[k]) / dt`` per row (rows, 3); the last row repeats the one before."""
    out = np.zeros_like(a)
    if a.shape[0] > 1:
        out[:-1] = np.diff(a, axis=0) / dt_s
        out[-1] = out[-2]
    return out


def _held(v: FloatArray, a: FloatArray, dt_s: float) -> FloatArray:
    """The acceleration each period holds on average, ``(v[k+1] - v[k]) / dt`` (rows, 3):
    the flat model's piecewise-constant input that the reference's own velocity change
    asks for (the MPC's reference input); the last row is ``a``'s."""
    out = np.array(a, dtype=float, copy=True)
    if v.shape[0] > 1:
        out[:-1] = np.diff(v, axis=0) / dt_s
    return out


@njit(cache=True, nogil=True)
def _flat_state_into(x: FloatArray, out: FloatArray) -> None:
    """Position, velocity and the ZYX yaw of the rigid-body state ``x`` into ``out`` (7,):
    the yaw extracted as :func:`~..geometry.frames.euler_zyx_from_quat` does (roll, then
    pitch, then the yaw of what remains: exact at +-90 deg pitch too)."""
    w, qx, qy, qz = x[dyn.QUAT], x[dyn.QUAT + 1], x[dyn.QUAT + 2], x[dyn.QUAT + 3]
    n = w * w + qx * qx + qy * qy + qz * qz
    s = 2.0 / n if n > 0.0 else 0.0
    r00 = 1.0 - s * (qy * qy + qz * qz)
    r01 = s * (qx * qy - w * qz)
    r02 = s * (qx * qz + w * qy)
    r10 = s * (qx * qy + w * qz)
    r11 = 1.0 - s * (qx * qx + qz * qz)
    r12 = s * (qy * qz - w * qx)
    r20 = s * (qx * qz - w * qy)
    r21 = s * (qy * qz + w * qx)
    r22 = 1.0 - s * (qx * qx + qy * qy)
    roll = math.atan2(r21, r22)
    pitch = math.atan2(-r20, math.hypot(r21, r22))
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    for i in range(6):
        out[i] = x[i]
    out[6] = math.atan2(r10 * cp + r11 * sr * sp + r12 * cr * sp,
                        r00 * cp + r01 * sr * sp + r02 * cr * sp)


class Termination(Enum):
    """Why a run ended."""

    FINISHED = "finished"
    CRASHED = "crashed"
    TIME_LIMIT = "time_limit"


@dataclass(frozen=True)
class SimConfig:
    """Simulation settings.

    Attributes:
        physics_dt_s: Integration step of the rigid body and the body-rate loop (1 kHz).
        duration_s: Time limit; None: the trajectory's duration plus ``extra_time_s``.
        extra_time_s: Slack after the trajectory's end with the default time limit.
        wind, noise: Disturbances (seeded by the generator given to the simulation).
        race: Gate frame size, drone radius, bounds margin.
        log: Keep the per-step flight log (positions are always kept for the referee).
    """

    physics_dt_s: float = 0.001
    duration_s: float | None = None
    extra_time_s: float = 5.0
    wind: WindConfig = field(default_factory=WindConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    race: RaceConfig = field(default_factory=RaceConfig)
    log: bool = True


class ReferenceSampler:
    """The trajectory as the controllers see it, extended past its end at constant velocity."""

    def __init__(self, traj: Trajectory) -> None:
        self.traj = traj
        self.t_end = traj.duration_s
        p, v, _ = traj.evaluate_up_to(self.t_end, 2)
        self._p_end, self._v_end = p, v

    def sample_jerk(self, t: ArrayLike) -> FloatArray:
        """The reference jerk (N, 3), world m/s^3, at times ``t`` (zero past the end, and for
        a trajectory of degree below 3)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if self.traj.degree < 3:
            return np.zeros((t.size, 3))
        j = np.array(self.traj.evaluate(t, 3), dtype=float).reshape(t.size, 3)
        j[t > self.t_end] = 0.0
        return j

    def sample(self, t: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray,
                                             FloatArray]:
        """Position, velocity, acceleration (N, 3), yaw and yaw rate (N,) at times ``t``."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        p, v, a = self.traj.evaluate_up_to(t, 2)
        psi, rate = self.traj.yaw(t)
        after = t > self.t_end
        if after.any():
            dt = (t[after] - self.t_end)[:, None]
            p[after] = self._p_end + self._v_end * dt
            v[after] = self._v_end
            a[after] = 0.0
            rate = np.where(after, 0.0, rate)
        return p, v, a, psi, rate


@dataclass(frozen=True, eq=False)
class SimResult:
    """A finished run.

    Attributes:
        termination: Why it ended; ``crash_reason`` says more when crashed.
        times_s: Physics-step times (M,); ``states`` (M, 17) the true state after each step.
        reference: Reference position, velocity (M, 3) and yaw (M,) at those times.
        inner_log: Per-step inner-loop log (M, K), columns ``inner.LOG_COLUMNS``.
        outer_times_s: Outer-loop times (C,); ``commands`` (C, 5): accel_des (3), yaw_des,
            yaw_rate_ff; ``solve_ms`` (C,) the controller's wall time per call.
        predicted, predicted_reference: The MPC's predicted positions and the reference over
            its horizon at every outer step, (C, N, 3) ((C, 0, 3) for the LQR).
        metrics: The ``simulate --json`` numbers.
    """

    termination: Termination
    crash_reason: CrashReason | None
    gates_passed: int
    gates_total: int
    lap_times_s: tuple[float, ...]
    passage_times_s: tuple[float, ...]
    times_s: FloatArray
    states: FloatArray
    reference_position: FloatArray
    reference_velocity: FloatArray
    reference_yaw: FloatArray
    inner_log: FloatArray
    outer_times_s: FloatArray
    commands: FloatArray
    solve_ms: FloatArray
    fallbacks: int
    wall_time_s: float
    metrics: dict[str, object]
    predicted: FloatArray
    predicted_reference: FloatArray


START_MATCH_M = 1e-6  # a trajectory beginning this close to the effective start starts there


def initial_state(track: Track, traj: Trajectory, vehicle: Vehicle) -> FloatArray:
    """At rest at the start pose (hovering, or resting on the ground); for a track without one,
    at rest at its :func:`~trackdesigner.core.track.model.effective_start` (before gate 1,
    where the planner begins) if the trajectory begins there, else on the trajectory's
    initial state with the attitude its acceleration needs (a trajectory from elsewhere)."""
    start = effective_start(track)
    pos = np.array(start.position)
    p, v, a = traj.evaluate_up_to(0.0, 2)
    if track.start is not None or (np.linalg.norm(p - pos) <= START_MATCH_M
                                   and np.linalg.norm(v) <= START_MATCH_M):
        if pos[2] <= GROUND_START_M:
            return dyn.resting_state(vehicle, pos, start.yaw_rad)
        return dyn.hover_state(vehicle, pos, start.yaw_rad)
    psi, _ = traj.yaw(0.0)
    x = dyn.hover_state(vehicle, p, float(psi))
    x[dyn.VEL:dyn.VEL + 3] = v
    from trackdesigner.core.vehicle.flatness import desired_attitude

    # tilt first from the level attitude at the heading: any thrust direction, inverted too
    level = np.ascontiguousarray(x[dyn.QUAT:dyn.QUAT + 4], dtype=float)
    q = desired_attitude(np.ascontiguousarray(a, dtype=float), float(psi), level)
    x[dyn.QUAT:dyn.QUAT + 4] = q if q[0] >= 0.0 else -q
    return x


class Simulation:
    """One flight, advanced an outer-loop period at a time."""

    def __init__(self, track: Track, traj: Trajectory, vehicle: Vehicle,
                 controller: OuterController, config: SimConfig | None = None,
                 rng: np.random.Generator | None = None,
                 gains: InnerLoopGains | None = None, ilc: ILCConfig | None = None,
                 plant: Vehicle | None = None) -> None:
        """``ilc``: learn a correction of the reference across laps (:mod:`~..control.ilc`)
        on a closed track flown for more than one lap; None: fly the reference as planned.
        ``plant``: the vehicle that really flies when it is not the one the controllers and
        the inner loops are built for (``vehicle``), e.g. a mass error; None: the same."""
        self.config = cfg = config or SimConfig()
        if not 1e-4 <= cfg.physics_dt_s <= 0.01:
            raise InvalidOptionError(f"physics step must be 0.1-10 ms, got {cfg.physics_dt_s}")
        steps = controller.dt_s / cfg.physics_dt_s
        if abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
            raise InvalidOptionError(
                f"the controller period {controller.dt_s} s must be a multiple of the physics "
                f"step {cfg.physics_dt_s} s")
        self.n_inner = round(steps)
        if track.start is not None and track.start.position[2] < 0.0:
            raise InvalidTrackError("start.position[2]",
                                    "the start is below the simulator's ground (z = 0)")
        self.track, self.traj, self.vehicle, self.controller = track, traj, vehicle, controller
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.duration_s = (cfg.duration_s if cfg.duration_s is not None
                           else traj.duration_s + cfg.extra_time_s)
        if not (np.isfinite(self.duration_s) and self.duration_s > 0):
            raise InvalidOptionError(f"duration must be positive, got {self.duration_s}")
        self.params = dyn.pack_vehicle(vehicle)
        self.plant = plant if plant is not None else vehicle
        self.plant_params = dyn.pack_vehicle(plant) if plant is not None else self.params
        self.gains = pack_gains(gains or default_gains(vehicle))
        self.wind = Wind(cfg.wind, self.rng)
        self.noise = StateNoise(cfg.noise, self.rng)
        self._dt_physics = float(cfg.physics_dt_s)
        self._step_offsets = np.arange(self.n_inner + 1, dtype=np.float64) * self._dt_physics
        law = getattr(controller, "command", None)  # a compiled law on plain arrays (LQR)
        self._law: Callable[..., FloatArray] | None = law if callable(law) else None
        self._jerk_ff = np.zeros(3)
        # run() flies an LQR's periods in compiled batches (the same arithmetic, draws and
        # referee as step by step; its solve times are not taken per period there)
        self._batchable = isinstance(controller, LQRController)
        n_cfg = cfg.noise
        self._noisy = (n_cfg.position_std_m > 0.0 or n_cfg.velocity_std_mps > 0.0
                       or n_cfg.yaw_std_rad > 0.0)
        self.referee = Referee(track, cfg.race)
        self.sampler = ReferenceSampler(traj)
        self.x = initial_state(track, traj, vehicle)
        self.ctrl = new_inner_state()
        self.t = 0.0
        """The flight's clock, s: the time flown (the referee's passage and lap times are on
        it). ``clock_offset_s + k dt``; a flight continued from another one
        (:meth:`continue_from`) goes on on that one's clock."""
        self.k = 0
        """The outer step: the row of the precomputed reference the controller uses next."""
        self.clock_offset_s = 0.0
        """``t - k dt``, s: 0 unless the flight was continued from another one."""
        self.reference_offset_s = 0.0
        """The reference row ``k`` is the trajectory at ``k dt + reference_offset_s`` (s): 0
        unless a re-timing put the reference between the grid's steps."""
        n_outer = int(np.ceil(self.duration_s / controller.dt_s - 1e-9))
        self.n_outer_max = n_outer
        self.horizon_steps = int(controller.horizon_steps)
        self._outer_t = (np.arange(n_outer + self.horizon_steps + 1, dtype=np.float64)
                         * controller.dt_s)
        self._ref: tuple[FloatArray, ...] = self.sampler.sample(self._outer_t)
        p, v, a, psi, rate = self._ref
        # Over each period the inner loop ramps the command from a(t_k) along the jerk: the
        # secant (a(t_k+1) - a(t_k)) / dt follows the reference's acceleration to the next
        # step (its derivative at t_k alone would start a race line's take-off, where the
        # jerk is zero and the snap large, a whole period late).
        self._ref_jerk = _secant(a, controller.dt_s)
        self._ref_states = np.column_stack([p, v, psi])
        self._ref_inputs = np.column_stack([_held(v, a, controller.dt_s), rate])
        self.passages_per_lap = max(1, len(track.passages) // max(1, track.laps))
        self.learner: LapLearner | None = None
        if ilc is not None and track.closed and track.laps > 1:
            self.learner = LapLearner(self._outer_t, traj.gate_times_s, self.passages_per_lap,
                                      controller.dt_s, ilc)
        m = n_outer * self.n_inner
        self.path = np.empty((m + 1, 3))
        self.path[0] = self.x[:3]
        self.states = np.empty((m, dyn.STATE_SIZE)) if cfg.log else np.empty((0, dyn.STATE_SIZE))
        self.inner_log = (np.empty((m, len(LOG_COLUMNS))) if cfg.log
                          else np.empty((0, len(LOG_COLUMNS))))
        self.commands = np.empty((n_outer, 5))
        self.solve_ms = np.empty(n_outer)
        self.fallbacks = 0
        self.last_output: ControlOutput | None = None
        nh = self.horizon_steps if cfg.log else 0
        self.predicted = np.zeros((n_outer, nh, 3))
        self.predicted_reference = np.zeros((n_outer, nh, 3))
        controller.reset()

    @property
    def done(self) -> bool:
        r = self.referee
        return r.finished or r.crashed or self.k >= self.n_outer_max

    def reference_at(self, j: int) -> Reference:
        p, v, a, psi, rate = self._ref
        return Reference(p[j], v[j], a[j], float(psi[j]), float(rate[j]), self._ref_jerk[j])

    @property
    def plan_time_s(self) -> float:
        """The trajectory's time (s) of the reference the controller tracks now (row ``k``;
        during a re-timing's blend, of the trajectory blended into). It differs from the
        flight's clock :attr:`t` once the flight was continued on another trajectory."""
        return self.k * self.controller.dt_s + self.reference_offset_s

    @property
    def reference_position_m(self) -> FloatArray:
        """The reference position (3,), world m, the controller tracks at the current state
        (row ``k`` of the precomputed reference, blends included): the position error's."""
        return self.reference_rows(self.k, 1)[0][0]

    @property
    def outer_times_s(self) -> FloatArray:
        """Times (s) of the outer steps the reference is precomputed for, shape (K,)."""
        return self._outer_t

    def reference_rows(self, k0: int, count: int) -> tuple[FloatArray, ...]:
        """The reference the controller sees at outer steps k0..k0+count-1: position,
        velocity, acceleration (count, 3) world m, m/s, m/s^2; yaw, yaw rate (count,) rad,
        rad/s. Past the precomputed steps, sampled from the trajectory (its end held)."""
        n = self._ref[0].shape[0]
        idx = np.arange(k0, k0 + count)
        inside = idx < n
        out = tuple(x[np.minimum(idx, n - 1)].copy() for x in self._ref)
        if not inside.all():
            extra = self.sampler.sample(idx[~inside] * self.controller.dt_s
                                        + self.reference_offset_s)
            for o, e in zip(out, extra, strict=True):
                o[~inside] = e
        return out

    def reference_jerk_rows(self, k0: int, count: int) -> FloatArray:
        """The reference jerk (count, 3), world m/s^3, the controller sees at outer steps
        k0..k0+count-1 (past the precomputed steps, sampled from the trajectory)."""
        n = self._ref_jerk.shape[0]
        idx = np.arange(k0, k0 + count)
        out = self._ref_jerk[np.minimum(idx, n - 1)].copy()
        inside = idx < n
        if not inside.all():
            out[~inside] = self.sampler.sample_jerk(idx[~inside] * self.controller.dt_s
                                                    + self.reference_offset_s)
        return out

    def set_reference(self, p: FloatArray, v: FloatArray, a: FloatArray, psi: FloatArray,
                      rate: FloatArray, jerk: FloatArray | None = None, *,
                      time_offset_s: float | None = None) -> None:
        """Replace the precomputed reference (shapes as :meth:`reference_rows`, one row per
        outer step of :attr:`outer_times_s`): e.g. a blend from another trajectory. ``jerk``
        (rows, 3) m/s^3; None: the secant of ``a`` to the next outer step. ``time_offset_s``:
        the rows are the trajectory at ``outer_times_s + time_offset_s`` (s; sets
        :attr:`reference_offset_s`, where the reference is sampled past the rows and
        :attr:`plan_time_s`); None: unchanged."""
        if time_offset_s is not None and not math.isfinite(time_offset_s):
            raise ValueError(f"the reference's time offset must be finite, got {time_offset_s}")
        rows = self._outer_t.shape[0]
        ref = tuple(np.array(x, dtype=float) for x in (p, v, a, psi, rate))
        shapes = ((rows, 3), (rows, 3), (rows, 3), (rows,), (rows,))
        if any(x.shape != shape for x, shape in zip(ref, shapes, strict=True)):
            raise ValueError(f"reference shapes must be {shapes}, got {[x.shape for x in ref]}")
        if jerk is None:
            j = _secant(ref[2], self.controller.dt_s)
        else:
            j = np.array(jerk, dtype=float)
            if j.shape != (rows, 3):
                raise ValueError(f"reference jerk shape must be {(rows, 3)}, got {j.shape}")
        self._ref = ref
        self._ref_jerk = j
        self._ref_states = np.column_stack([ref[0], ref[1], ref[3]])
        self._ref_inputs = np.column_stack([_held(ref[1], ref[2], self.controller.dt_s),
                                            ref[4]])
        if time_offset_s is not None:
            self.reference_offset_s = float(time_offset_s)

    def continue_from(self, other: Simulation, k: int) -> None:
        """Take over ``other``'s flight (rigid body and inner-loop state, the race so far) at
        this simulation's outer step ``k``: the same vehicle flying on, another reference.
        The flight's clock :attr:`t` runs on from ``other.t`` (the time flown, whatever ``k``
        is on this reference's grid), so the referee's times stay the time flown."""
        if not 0 <= k < self.n_outer_max:
            raise ValueError(f"step {k} is outside 0..{self.n_outer_max - 1}")
        self.x = other.x.copy()
        self.ctrl = other.ctrl.copy() if hasattr(other.ctrl, "copy") else other.ctrl
        self.k, self.t = k, other.t
        self.clock_offset_s = other.t - k * self.controller.dt_s
        self.path[k * self.n_inner] = self.x[:3]
        self.referee.carry_over(other.referee)

    def flat_state(self) -> FloatArray:
        """What the controller sees: position, velocity, yaw (with the configured noise)."""
        out = np.empty(7)
        _flat_state_into(self.x, out)
        if self._noisy:
            p, v, psi = self.noise.apply(out[0:3], out[3:6], float(out[6]))
            out[0:3], out[3:6], out[6] = p, v, psi
        return out

    def step(self) -> ControlOutput:
        """Advance one outer-loop period (controller, then ``n_inner`` physics steps); the
        controller's output for it."""
        out = self._advance()
        if out is None:  # the compiled law's command, as an output
            c = self.commands[self.k - 1]
            out = ControlOutput(c[0:3].copy(), float(c[3]), float(c[4]), _NO_POSITIONS,
                                _NO_POSITIONS, False, self._jerk_ff.copy())
        self.last_output = out
        return out

    def _advance(self) -> ControlOutput | None:
        """One outer-loop period; the controller's output, or None where the controller's
        compiled law (the LQR's) ran on the precomputed rows without building one."""
        k, n = self.k, self.n_inner
        state = self.flat_state()
        if self.learner is not None:  # the error against the planned reference
            self.learner.record(k, self._ref[0][k] - self.learner.delta[k] - state[:3])
        law = self._law
        out: ControlOutput | None = None
        t0 = time.perf_counter()
        if law is not None:
            p, v, a, psi, rate = self._ref
            cmd = law(state, p[k], v[k], a[k], float(psi[k]), float(rate[k]),
                      self._ref_jerk[k])
            accel, yaw_des, yaw_ff, jerk = cmd[0:3], float(psi[k]), float(cmd[3]), cmd[4:7]
            self._jerk_ff = jerk
        else:
            horizon = None
            if self.horizon_steps:
                end = k + self.horizon_steps + 1
                horizon = Horizon(self._ref_states[k:end], self._ref_inputs[k:end])
            out = self.controller.control(state, self.reference_at(k), horizon)
            accel = np.ascontiguousarray(out.accel_des_mps2, dtype=float)
            jerk = np.ascontiguousarray(out.jerk_ff_mps3, dtype=float)
            yaw_des, yaw_ff = out.yaw_des_rad, out.yaw_rate_ff_rad_s
        self.solve_ms[k] = (time.perf_counter() - t0) * 1e3
        if out is not None:
            self.fallbacks += int(out.fallback)
            if self.predicted.shape[1] and out.predicted.shape == self.predicted.shape[1:]:
                self.predicted[k] = out.predicted
                self.predicted_reference[k] = out.reference_horizon
        row = self.commands[k]
        row[0:3] = accel
        row[3], row[4] = yaw_des, yaw_ff
        wind = self.wind.next_steps(n, self._dt_physics)
        lo = k * n
        log = self.inner_log[lo:lo + n] if self.config.log else self.inner_log
        self.x = run_inner(self.x, self.ctrl, accel, yaw_des, yaw_ff, n, self._dt_physics,
                           self.params, self.gains, wind, self.path[lo:lo + n + 1], log,
                           self.states[lo:lo + n] if self.config.log else self.states,
                           jerk, self.plant_params)
        self.referee.update(self.path[lo:lo + n + 1], self.t + self._step_offsets,
                            checked=False)
        self.k += 1
        self.t = self.clock_offset_s + self.k * self.controller.dt_s
        if self.learner is not None and self.learner.due(self.k * self.controller.dt_s):
            self._learn()
        return out

    def _advance_batch(self, periods: int) -> None:
        """``periods`` outer periods of the LQR in one compiled call (not the first: the
        referee's first update is the Python one), stopping after the period in which the
        race ended, as :meth:`_advance` would; the random draws (noise, then the wind, per
        period) come in the same order. With learning across laps the errors are recorded as
        :meth:`_advance` records them, and :meth:`run` ends a batch where a lap is learned."""
        ctrl = self.controller
        assert isinstance(ctrl, LQRController)
        n, k0 = self.n_inner, self.k
        noise = np.zeros((periods, 7))
        wind = np.empty((periods, n, 3))
        for i in range(periods):
            if self._noisy:
                p, v, psi = self.noise.apply(np.zeros(3), np.zeros(3), 0.0)
                noise[i, 0:3], noise[i, 3:6], noise[i, 6] = p, v, psi
            wind[i] = self.wind.next_steps(n, self._dt_physics)
        ob = ctrl.observer
        obs = ((ob.s, ob.started, ob.m, ob.L, ob.A, ob.B, ob.config.max_accel_mps2)
               if ob is not None else (ctrl._dummy_s, ctrl._dummy_flag, ctrl._dummy_m,
                                       ctrl._dummy_L, ctrl._dummy_A, ctrl._dummy_B, 0.0))
        o_s, o_started, o_m, o_L, o_A, o_B, o_limit = obs
        r = self.referee
        p, v, a, psi, rate = self._ref
        log_on = self.config.log
        x = self.x.copy()
        done = _lqr_batch(
            k0, periods, x, self.ctrl, p, v, a, psi, rate, self._ref_jerk, ctrl.K, ctrl._lim,
            ctrl._drag, ob is not None, o_s, o_started, o_m, o_L, o_A, o_B, o_limit, noise,
            wind, n, self._dt_physics,
            self.controller.dt_s, self.clock_offset_s, self.params, self.gains,
            self.plant_params, self.path,
            self.inner_log, self.states, log_on, self.commands, r._gates, r._passage_gates,
            r._obstacles, r._params, r._istate, r._fstate, r._ptimes, ctrl._out)
        self.x = x
        self.solve_ms[k0:k0 + done] = np.nan
        self._jerk_ff = ctrl._out[4:7].copy()
        learner = self.learner
        if learner is not None:  # the errors _advance records, against the planned reference
            ks = np.arange(k0, k0 + done)
            seen = self.path[ks * n] + noise[:done, 0:3]  # the position the law was given
            for i, k in enumerate(ks):
                learner.record(int(k), p[k] - learner.delta[k] - seen[i])
        self.k = k0 + done
        self.t = self.clock_offset_s + self.k * self.controller.dt_s
        if learner is not None and learner.due(self.k * self.controller.dt_s):
            self._learn()

    def _learn(self) -> None:
        """The next lap's reference: the planned one plus the learned correction (position,
        and its derivatives on the velocity and the acceleration)."""
        learner = self.learner
        assert learner is not None
        dt = self.controller.dt_s
        old = learner.delta.copy()
        old_v = np.gradient(old, dt, axis=0)
        old_a = np.gradient(old_v, dt, axis=0)
        learner.corrections()
        dv, da = learner.derivatives()
        p, v, a, psi, rate = self._ref
        self.set_reference(p - old + learner.delta, v - old_v + dv, a - old_a + da, psi, rate)

    def run(self, progress: Callable[[float], object] | None = None,
            before_step: Callable[[], object] | None = None) -> SimResult:
        """Run to the end; ``progress`` (optional) is called with the fraction done (every
        1 %), ``before_step`` (optional) before every step: raising there abandons the run
        (e.g. a cancelled job)."""
        wall0 = time.perf_counter()
        every = max(1, self.n_outer_max // 100)
        referee, n_max = self.referee, self.n_outer_max
        while referee.racing and self.k < n_max:
            if before_step is not None:
                before_step()
            if self.k > 0 and self._batchable:
                periods = min(BATCH_PERIODS, n_max - self.k)
                due = (self.learner.next_due_step(self.controller.dt_s)
                       if self.learner is not None else None)
                if due is not None and due > self.k:  # stop where the next lap is learned
                    periods = min(periods, due - self.k)
                self._advance_batch(periods)
            else:
                self.last_output = self._advance() or self.last_output
            if progress is not None and self.k % every == 0:
                progress(self.k / self.n_outer_max)
        return self.result(time.perf_counter() - wall0)

    def result(self, wall_time_s: float) -> SimResult:
        r = self.referee
        m = self.k * self.n_inner
        times = (np.arange(m, dtype=np.float64) + 1) * self.config.physics_dt_s
        if r.crashed:
            term = Termination.CRASHED
        elif r.finished:
            term = Termination.FINISHED
        else:
            term = Termination.TIME_LIMIT
        p_ref, v_ref, _, psi_ref, _ = self.sampler.sample(times)
        states = self.states[:m] if self.config.log else np.empty((0, dyn.STATE_SIZE))
        metrics = flight_metrics(self, times, states, p_ref, v_ref, term, wall_time_s)
        return SimResult(term, r.crash_reason, r.gates_passed, r.gates_total,
                         tuple(r.lap_times_s), tuple(r.passage_times_s), times, states,
                         p_ref, v_ref, psi_ref,
                         self.inner_log[:m] if self.config.log else self.inner_log,
                         self._outer_t[:self.k], self.commands[:self.k],
                         self.solve_ms[:self.k], self.fallbacks, wall_time_s, metrics,
                         self.predicted[:self.k], self.predicted_reference[:self.k])


MISS_SLACK_S = 0.5  # a passage counts as missed once the flight went on this long after it


def flight_outcome(term: Termination, gates_passed: int, gate_times_s: Iterable[float],
                   sim_time_s: float) -> str:
    """``finished``, ``crashed``, ``missed_gate`` (a passage due ``MISS_SLACK_S`` before the
    flight ended was not made) or ``time_limit`` (the time limit came before the remaining
    passages were due)."""
    if term is Termination.FINISHED:
        return "finished"
    if term is Termination.CRASHED:
        return "crashed"
    due = sum(1 for t in gate_times_s if t <= sim_time_s - MISS_SLACK_S)
    return "missed_gate" if gates_passed < due else "time_limit"


def flight_metrics(sim: Simulation, times: FloatArray, states: FloatArray, p_ref: FloatArray,
                   v_ref: FloatArray, term: Termination, wall_time_s: float
                   ) -> dict[str, object]:
    """The summary numbers of a run (the ``simulate --json`` keys)."""
    r = sim.referee
    pos = sim.path[1:times.size + 1]
    err = np.linalg.norm(pos - p_ref, axis=1) if times.size else np.zeros(1)
    if states.size:
        vel = states[:, dyn.VEL:dyn.VEL + 3]
        verr = np.linalg.norm(vel - v_ref, axis=1)
        speed = np.linalg.norm(vel, axis=1)
        q = states[:, dyn.QUAT:dyn.QUAT + 4]
        bz = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)  # world z of the body z axis
        tilt = np.degrees(np.arccos(np.clip(bz, -1.0, 1.0)))
    else:
        verr = speed = tilt = np.zeros(1)
    logged = sim.config.log and times.size > 0
    saturated = (sim.inner_log[:times.size, LOG_SATURATED] != 0.0) if logged else None
    sim_time = float(times[-1]) if times.size else 0.0
    length = float(np.sum(np.linalg.norm(np.diff(sim.path[:times.size + 1], axis=0), axis=1)))
    timed = sim.solve_ms[:sim.k]
    timed = timed[np.isfinite(timed)]  # the compiled LQR batches are not timed per period
    solve = timed if timed.size else np.zeros(1)
    return {
        "controller": sim.controller.name,
        "completed": term is Termination.FINISHED,
        "crashed": term is Termination.CRASHED,
        "crash_reason": r.crash_reason.value if r.crash_reason is not None else None,
        "crash_detail": r.crash_detail,
        "gates_passed": r.gates_passed,
        "gates_total": r.gates_total,
        "lap_times_s": [float(x) for x in r.lap_times_s],
        "rmse_position_m": float(np.sqrt(np.mean(err**2))),
        "lap_rmse_position_m": lap_rmse_m(sim, times, err),
        "max_position_error_m": float(err.max()),
        "rmse_velocity_mps": float(np.sqrt(np.mean(verr**2))),
        "mean_speed_mps": length / sim_time if sim_time > 0 else 0.0,
        "max_speed_mps": float(speed.max()),
        "max_tilt_deg": float(tilt.max()),
        **tilt_and_saturation(times, tilt, saturated, sim.commands[:sim.k],
                              sim.vehicle.max_tilt_rad, sim.config.physics_dt_s),
        "sim_time_s": sim_time,
        "wall_time_s": wall_time_s,
        "realtime_factor": sim_time / wall_time_s if wall_time_s > 0 else float("inf"),
        "controller_solve_ms_p50": float(np.percentile(solve, 50)),
        "controller_solve_ms_p99": float(np.percentile(solve, 99)),
        "controller_fallbacks": sim.fallbacks,
        "termination": term.value,
        "outcome": flight_outcome(term, r.gates_passed, sim.traj.gate_times_s, sim_time),
    }


def commanded_tilt_deg(commands: FloatArray) -> FloatArray:
    """The tilt (deg) of the thrust direction ``a_des + g e_z`` the outer controller asked for
    at each of its steps (``commands`` (C, 5): accel_des (3) m/s^2, ...), before the inner
    loop bounds it to the vehicle's tilt limit."""
    f = np.array(commands[:, :3], dtype=float)
    f[:, 2] += GRAVITY_MPS2
    return np.degrees(np.arctan2(np.hypot(f[:, 0], f[:, 1]), f[:, 2]))


def longest_run(flags: np.ndarray) -> int:
    """The length of the longest run of True in ``flags`` (1-d bool)."""
    if not flags.any():
        return 0
    padded = np.concatenate([[False], flags, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return int((edges[1::2] - edges[::2]).max())


def tilt_and_saturation(times: FloatArray, tilt_deg: FloatArray, saturated: np.ndarray | None,
                        commands: FloatArray, max_tilt_rad: float, dt_s: float
                        ) -> dict[str, object]:
    """The flight's tilt against the vehicle's limit and its rotor saturation.

    ``times`` (M,) s and ``tilt_deg`` (M,) the flown tilt per physics step, ``saturated``
    (M,) bool (the mixer saturated: a rotor at its minimum or maximum speed; None without
    a log) at the physics step ``dt_s`` s, ``commands`` the outer controller's (C, 5),
    ``max_tilt_rad`` the vehicle's (pi: no limit). Keys: ``max_tilt_time_s`` (when the peak
    tilt was flown), ``max_commanded_tilt_deg`` (the outer controller's peak, before the
    inner loop's tilt bound), ``rotor_saturated_fraction`` (the share of the flight's time
    with a rotor saturated) and ``longest_rotor_saturation_s`` (None without a log),
    ``tilt_limit_deg`` (None: no limit) and ``tilt_limit_exceeded`` (the peak above the
    limit by more than ``TILT_LIMIT_TOLERANCE_DEG``)."""
    limited = max_tilt_rad < math.pi
    peak = int(np.argmax(tilt_deg)) if times.size and tilt_deg.size == times.size else None
    commanded = commanded_tilt_deg(commands) if commands.size else np.zeros(1)
    limit_deg = math.degrees(max_tilt_rad) if limited else None
    return {
        "max_tilt_time_s": float(times[peak]) if peak is not None else None,
        "max_commanded_tilt_deg": float(commanded.max()),
        "rotor_saturated_fraction": (float(saturated.mean()) if saturated is not None
                                     and saturated.size else None),
        "longest_rotor_saturation_s": (longest_run(saturated) * dt_s if saturated is not None
                                       else None),
        "tilt_limit_deg": limit_deg,
        "tilt_limit_exceeded": bool(limit_deg is not None and tilt_deg.size > 0 and
                                    float(tilt_deg.max()) > limit_deg + TILT_LIMIT_TOLERANCE_DEG),
    }


@njit(cache=True, nogil=True)
def _lqr_batch(k0: int, periods: int, x: FloatArray, ctrl: FloatArray, p: FloatArray,
               v: FloatArray, a: FloatArray, psi: FloatArray, rate: FloatArray,
               jerk_ref: FloatArray, K: FloatArray, lim: FloatArray, drag: FloatArray,
               observe: bool, s: FloatArray, started: np.ndarray, m: FloatArray, L: FloatArray,
               A: FloatArray, B: FloatArray, obs_limit: float, noise: FloatArray,
               wind: FloatArray, n: int, dt: float, dt_outer: float, t_offset: float,
               params: FloatArray,
               gains: FloatArray, plant: FloatArray, path: FloatArray, inner_log: FloatArray,
               states: FloatArray, log_on: bool, commands: FloatArray, gates: FloatArray,
               passage_gates: np.ndarray, obstacles: FloatArray, rparams: FloatArray,
               istate: np.ndarray, fstate: FloatArray, ptimes: FloatArray, out: FloatArray
               ) -> int:
    """Outer periods k0 .. k0 + periods - 1 of an LQR flight (``x`` updated in place): per
    period the flat state (plus ``noise[i]``), the LQR's law, the inner loops and the rigid
    body (``wind[i]``), then the referee (on the flight's clock, ``t_offset + k dt_outer``
    s); stops after the period in which the race ended. Returns the periods flown."""
    state = np.empty(7)
    target = np.empty(4)
    times = np.empty(n + 1)
    no_log = np.empty((0, inner_log.shape[1]))
    no_states = np.empty((0, states.shape[1]))
    for i in range(periods):
        k = k0 + i
        _flat_state_into(x, state)
        for j in range(7):
            state[j] += noise[i, j]
        lqr_law(state, p[k], v[k], a[k], psi[k], rate[k], jerk_ref[k], K, lim, drag, observe,
                s, started, m, L, A, B, obs_limit, out)
        for j in range(3):
            commands[k, j] = out[j]
            target[j] = out[j]
        commands[k, 3] = psi[k]
        commands[k, 4] = out[3]
        target[3] = psi[k]
        lo = k * n
        xn = run_steps(x, ctrl, MODE_ACCEL, target, out[3], n, dt, params, gains,
                             wind[i], path[lo:lo + n + 1],
                             inner_log[lo:lo + n] if log_on else no_log,
                             states[lo:lo + n] if log_on else no_states, out[4:7].copy(), plant)
        for j in range(x.shape[0]):
            x[j] = xn[j]
        t0 = t_offset + k * dt_outer
        for j in range(n + 1):
            times[j] = t0 + j * dt
        advance_referee(path[lo:lo + n + 1], times, gates, passage_gates, obstacles, rparams,
                        istate, fstate, ptimes)
        if istate[1] != 0 or istate[0] >= ptimes.shape[0]:
            return i + 1
    return periods


def lap_rmse_m(sim: Simulation, times: FloatArray, err: FloatArray) -> list[float | None]:
    """Position RMSE (m) against the planned reference per lap (:func:`~..control.ilc.
    lap_windows_s`: a closed multi-lap track's lap ends at its last passage, the braking to
    the hover after the last lap is in none; otherwise one lap, the whole flight); None for
    a lap not flown."""
    if not times.size:
        return [None]
    track = sim.track
    if track.closed and track.laps > 1:
        windows = lap_windows_s(sim.traj.gate_times_s, sim.passages_per_lap,
                                float(times[-1]))
    else:
        windows = [(0.0, float(times[-1]))]
    out: list[float | None] = []
    for lo, hi in windows:
        inside = (times > lo) & (times <= hi)
        out.append(float(np.sqrt(np.mean(err[inside] ** 2))) if inside.any() else None)
    return out


def simulate(track: Track, traj: Trajectory, vehicle: Vehicle, controller: OuterController,
             config: SimConfig | None = None, rng: np.random.Generator | None = None,
             progress: Callable[[float], object] | None = None) -> SimResult:
    """Fly ``traj`` through ``track`` with ``controller`` in the simulator, refereed, and
    return the run.

    The quadrotor starts at rest at the track's start pose (without one, before gate 1, where
    the planner begins). Every ``controller.dt_s`` the outer controller (LQR or MPC on the
    flat model) turns the reference into an acceleration and yaw command; the flatness map,
    an attitude PD at 500 Hz and a body-rate PID at 1 kHz turn it into rotor commands; the
    rigid body (rotor thrust and yaw torque, first-order motor lag, quadratic drag, ground
    contact) is integrated with RK4 every ``config.physics_dt_s`` (1 ms). The referee counts a
    gate when the drone's path crosses its plane inside the opening, forwards, in course
    order; touching a gate frame, an obstacle or the ground, or leaving the arena (else the
    track's box widened by 10 m), is a crash. The run ends when every passage is flown, at a
    crash, or at the time limit.

    Frames and units: world frame z up, metres, seconds, radians; quaternions wxyz, body to
    world; body rates in the body frame.

    Args:
        track: The course: the gates the referee counts, its obstacles and arena.
        traj: The reference, world frame, time from 0 s (e.g. ``plan.trajectory`` of
            ``trackdesigner.plan_trajectory``); past its end the reference goes on at its
            final velocity (at rest after the planner's braking to a hover).
        vehicle: The quadrotor flown (mass, inertia, rotors, drag, limits), e.g.
            ``get_vehicle("racer")``; the controller must be built for the same one.
        controller: The outer loop: ``LQRController(vehicle)`` (50 Hz) or
            ``MPCController(vehicle)`` (N = 10 at 20 Hz); its period must be a multiple of
            the physics step.
        config: Physics step, time limit (default the trajectory's duration + 5 s), wind,
            state noise, the referee's frame border and drone radius, whether to keep the
            per-step log (default :class:`SimConfig`).
        rng: The generator for the wind gusts and the noise (default
            ``np.random.default_rng(0)``: the same run every time).
        progress: Called with the fraction done (0 to 1), about every 1 % of the time limit.

    Returns:
        A :class:`SimResult`: ``termination`` (``FINISHED``, ``CRASHED``, ``TIME_LIMIT``),
        ``crash_reason``, ``gates_passed`` of ``gates_total``, ``lap_times_s`` and
        ``passage_times_s`` (s); per physics step ``times_s`` (M,) and ``states`` (M, 17):
        position (m) and velocity (m/s) in the world frame, the attitude quaternion (wxyz,
        body to world), the body rates (rad/s) and the four rotor speeds (rad/s), with the
        reference there (``reference_position`` (M, 3), ``reference_velocity`` (M, 3),
        ``reference_yaw`` (M,)); per controller step ``commands`` and ``solve_ms``; and
        ``metrics``, the numbers ``trackdesigner simulate --json`` prints (e.g.
        ``rmse_position_m``, ``max_speed_mps``).

    Raises:
        InvalidOptionError: a physics step outside 0.1-10 ms, a controller period that is
            not a multiple of it, or a time limit that is not positive.
        InvalidTrackError: a start pose below the ground.

    Example::

        from trackdesigner import (LQRController, default_track, get_vehicle,
                                   plan_trajectory, simulate)

        track, racer = default_track(), get_vehicle("racer")
        plan = plan_trajectory(track)      # as `trackdesigner solve`: within the racer's limits
        result = simulate(track, plan.trajectory, racer, LQRController(racer))
        print(result.termination.value, result.gates_passed, result.metrics["rmse_position_m"])
    """
    return Simulation(track, traj, vehicle, controller, config, rng).run(progress)

