"""The closed-loop simulation: outer controller (flat model) -> flatness map -> attitude loop
-> 1 kHz body-rate loop -> rotor dynamics -> rigid body, refereed by the race logic.

``Simulation`` advances one outer-loop period per :meth:`Simulation.step` (the designer's live
flight calls it in real time); :func:`simulate` runs a whole flight and returns a
:class:`SimResult` with the log and the metrics. Nothing here reads files, prints or owns a
thread; randomness comes only from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from numpy.typing import ArrayLike

from trackdesigner.core.control.base import ControlOutput, Horizon, OuterController, Reference
from trackdesigner.core.errors import InvalidOptionError, InvalidTrackError
from trackdesigner.core.geometry.frames import euler_zyx_from_quat
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.sim.disturbances import NoiseConfig, StateNoise, Wind, WindConfig
from trackdesigner.core.sim.referee import CrashReason, RaceConfig, Referee
from trackdesigner.core.track.model import Track, effective_start
from trackdesigner.core.vehicle import dynamics as dyn
from trackdesigner.core.vehicle.inner import (
    LOG_COLUMNS,
    InnerLoopGains,
    default_gains,
    new_inner_state,
    pack_gains,
    run_inner,
)
from trackdesigner.core.vehicle.params import Vehicle

GROUND_START_M = 0.05  # a start pose at or below this height rests on the ground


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
                 gains: InnerLoopGains | None = None) -> None:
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
        self.gains = pack_gains(gains or default_gains(vehicle))
        self.wind = Wind(cfg.wind, self.rng)
        self.noise = StateNoise(cfg.noise, self.rng)
        self.referee = Referee(track, cfg.race)
        self.sampler = ReferenceSampler(traj)
        self.x = initial_state(track, traj, vehicle)
        self.ctrl = new_inner_state()
        self.t = 0.0
        self.k = 0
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
            extra = self.sampler.sample(idx[~inside] * self.controller.dt_s)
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
            out[~inside] = self.sampler.sample_jerk(idx[~inside] * self.controller.dt_s)
        return out

    def set_reference(self, p: FloatArray, v: FloatArray, a: FloatArray, psi: FloatArray,
                      rate: FloatArray, jerk: FloatArray | None = None) -> None:
        """Replace the precomputed reference (shapes as :meth:`reference_rows`, one row per
        outer step of :attr:`outer_times_s`): e.g. a blend from another trajectory. ``jerk``
        (rows, 3) m/s^3; None: the secant of ``a`` to the next outer step."""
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

    def continue_from(self, other: Simulation, k: int) -> None:
        """Take over ``other``'s flight (rigid body and inner-loop state, the race so far) at
        this simulation's outer step ``k``: the same vehicle flying on, another reference."""
        if not 0 <= k < self.n_outer_max:
            raise ValueError(f"step {k} is outside 0..{self.n_outer_max - 1}")
        self.x = other.x.copy()
        self.ctrl = other.ctrl.copy() if hasattr(other.ctrl, "copy") else other.ctrl
        self.k, self.t = k, k * self.controller.dt_s
        self.path[k * self.n_inner] = self.x[:3]
        self.referee.carry_over(other.referee)

    def flat_state(self) -> FloatArray:
        """What the controller sees: position, velocity, yaw (with the configured noise)."""
        yaw = euler_zyx_from_quat(self.x[dyn.QUAT:dyn.QUAT + 4])[0]
        p, v, psi = self.noise.apply(self.x[0:3], self.x[3:6], yaw)
        return np.concatenate([p, v, [psi]])

    def step(self) -> ControlOutput:
        """Advance one outer-loop period (controller, then ``n_inner`` physics steps)."""
        k, n = self.k, self.n_inner
        horizon = None
        if self.horizon_steps:
            end = k + self.horizon_steps + 1
            horizon = Horizon(self._ref_states[k:end], self._ref_inputs[k:end])
        state, ref = self.flat_state(), self.reference_at(k)
        t0 = time.perf_counter()
        out = self.controller.control(state, ref, horizon)
        self.solve_ms[k] = (time.perf_counter() - t0) * 1e3
        self.fallbacks += int(out.fallback)
        if self.predicted.shape[1] and out.predicted.shape == self.predicted.shape[1:]:
            self.predicted[k] = out.predicted
            self.predicted_reference[k] = out.reference_horizon
        self.commands[k] = [*out.accel_des_mps2, out.yaw_des_rad, out.yaw_rate_ff_rad_s]
        wind = self.wind.sample(n, self.config.physics_dt_s)
        lo = k * n
        log = self.inner_log[lo:lo + n] if self.config.log else self.inner_log
        self.x = run_inner(self.x, self.ctrl, np.ascontiguousarray(out.accel_des_mps2, float),
                           out.yaw_des_rad, out.yaw_rate_ff_rad_s, n, self.config.physics_dt_s,
                           self.params, self.gains, wind, self.path[lo:lo + n + 1], log,
                           self.states[lo:lo + n] if self.config.log else self.states,
                           np.ascontiguousarray(out.jerk_ff_mps3, float))
        times = self.t + np.arange(n + 1, dtype=np.float64) * self.config.physics_dt_s
        self.referee.update(self.path[lo:lo + n + 1], times)
        self.k += 1
        self.t = self.k * self.controller.dt_s
        self.last_output = out
        return out

    def run(self, progress: Callable[[float], object] | None = None,
            before_step: Callable[[], object] | None = None) -> SimResult:
        """Run to the end; ``progress`` (optional) is called with the fraction done (every
        1 %), ``before_step`` (optional) before every step: raising there abandons the run
        (e.g. a cancelled job)."""
        wall0 = time.perf_counter()
        every = max(1, self.n_outer_max // 100)
        while not self.done:
            if before_step is not None:
                before_step()
            self.step()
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
    sim_time = float(times[-1]) if times.size else 0.0
    length = float(np.sum(np.linalg.norm(np.diff(sim.path[:times.size + 1], axis=0), axis=1)))
    solve = sim.solve_ms[:sim.k] if sim.k else np.zeros(1)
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
        "max_position_error_m": float(err.max()),
        "rmse_velocity_mps": float(np.sqrt(np.mean(verr**2))),
        "mean_speed_mps": length / sim_time if sim_time > 0 else 0.0,
        "max_speed_mps": float(speed.max()),
        "max_tilt_deg": float(tilt.max()),
        "sim_time_s": sim_time,
        "wall_time_s": wall_time_s,
        "realtime_factor": sim_time / wall_time_s if wall_time_s > 0 else float("inf"),
        "controller_solve_ms_p50": float(np.percentile(solve, 50)),
        "controller_solve_ms_p99": float(np.percentile(solve, 99)),
        "controller_fallbacks": sim.fallbacks,
        "termination": term.value,
        "outcome": flight_outcome(term, r.gates_passed, sim.traj.gate_times_s, sim_time),
    }


def simulate(track: Track, traj: Trajectory, vehicle: Vehicle, controller: OuterController,
             config: SimConfig | None = None, rng: np.random.Generator | None = None,
             progress: Callable[[float], object] | None = None) -> SimResult:
    """Fly ``traj`` through ``track`` with ``controller`` and return the result."""
    return Simulation(track, traj, vehicle, controller, config, rng).run(progress)

