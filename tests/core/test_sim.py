"""The closed loop: the LQR flies the built-in track; disturbances are seeded; logs line up."""

from __future__ import annotations

import numpy as np
import pytest

from trackdesigner.core.control.lqr import LQRController
from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.sim.disturbances import NoiseConfig, WindConfig
from trackdesigner.core.sim.simulation import SimConfig, Simulation, Termination, simulate
from trackdesigner.core.track.model import Track
from trackdesigner.core.vehicle import dynamics as dyn
from trackdesigner.core.vehicle.params import get_vehicle
from trackdesigner.io.builtin import default_track

from .helpers import curve_track


@pytest.fixture(scope="module")
def builtin_6mps():
    track = default_track()
    return track, plan_trajectory(track, timing=TimingSpec(speed_mps=6.0)).trajectory


def test_lqr_flies_the_builtin_track_at_6mps(builtin_6mps) -> None:
    track, traj = builtin_6mps
    racer = get_vehicle("racer")
    res = simulate(track, traj, racer, LQRController(racer))
    m = res.metrics
    assert res.termination is Termination.FINISHED
    assert m["gates_passed"] == m["gates_total"] == 15 and not m["crashed"]
    assert m["rmse_position_m"] < 0.1
    assert len(m["lap_times_s"]) == 1
    assert m["lap_times_s"][0] == pytest.approx(res.passage_times_s[-1])
    # The passage times follow the plan's gate times.
    assert np.allclose(res.passage_times_s, traj.gate_times_s, atol=0.1)


def test_log_shapes_and_reference_line_up(builtin_6mps) -> None:
    track, traj = builtin_6mps
    racer = get_vehicle("racer")
    res = simulate(track, traj, racer, LQRController(racer), SimConfig(duration_s=3.0))
    m = res.times_s.size
    assert res.termination is Termination.TIME_LIMIT
    assert res.states.shape == (m, dyn.STATE_SIZE) and res.reference_position.shape == (m, 3)
    assert np.allclose(res.reference_position, traj.evaluate(res.times_s))
    q = res.states[:, dyn.QUAT:dyn.QUAT + 4]
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
    assert res.commands.shape == (res.outer_times_s.size, 5)


def test_without_drag_compensation_the_error_grows(builtin_6mps) -> None:
    track, traj = builtin_6mps
    racer = get_vehicle("racer")
    cfg = SimConfig(duration_s=20.0)
    with_comp = simulate(track, traj, racer, LQRController(racer), cfg).metrics
    without = simulate(track, traj, racer, LQRController(racer, drag_compensation=False),
                       cfg).metrics
    assert without["rmse_position_m"] > 2 * with_comp["rmse_position_m"]


def test_disturbances_are_seeded_and_matter(builtin_6mps) -> None:
    track, traj = builtin_6mps
    racer = get_vehicle("racer")
    cfg = SimConfig(duration_s=8.0, wind=WindConfig((2.0, -1.0, 0.0), 1.0, 2.0),
                    noise=NoiseConfig(0.02, 0.05, 0.01))
    runs = [simulate(track, traj, racer, LQRController(racer), cfg, np.random.default_rng(s))
            for s in (7, 7, 8)]
    assert np.array_equal(runs[0].states, runs[1].states)
    assert not np.array_equal(runs[0].states, runs[2].states)
    calm = simulate(track, traj, racer, LQRController(racer), SimConfig(duration_s=8.0))
    assert runs[0].metrics["rmse_position_m"] > calm.metrics["rmse_position_m"]


def test_an_infeasible_reference_ends_in_a_crash_not_an_exception() -> None:
    track = curve_track(6, radius=4.0)
    racer = get_vehicle("racer")
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=25.0)).trajectory
    res = simulate(track, traj, racer, LQRController(racer))
    assert res.termination in (Termination.CRASHED, Termination.TIME_LIMIT)
    assert np.all(np.isfinite(res.states))


def test_crazyflie_flies_a_small_track() -> None:
    track = curve_track(5, radius=2.0, start=True, closed=True, laps=2)
    cf = get_vehicle("crazyflie")
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=1.0)).trajectory
    res = simulate(track, traj, cf, LQRController(cf))
    assert res.termination is Termination.FINISHED, res.metrics
    assert len(res.lap_times_s) == 2


def test_controller_period_must_fit_the_physics_step(builtin_6mps) -> None:
    track, traj = builtin_6mps
    racer = get_vehicle("racer")
    with pytest.raises(InvalidOptionError, match="multiple"):
        Simulation(track, traj, racer, LQRController(racer, rate_hz=30.0),
                   SimConfig(physics_dt_s=0.004))


def test_the_reference_carries_the_jerk_to_the_controller(builtin_6mps) -> None:
    """Over each period the command ramps from the reference's acceleration at the step to
    the next step's: the controllers see the secant jerk (a(t_k+1) - a(t_k)) / dt (zero past
    the end), the LQR hands it on with the rate of the drag compensation, and the MPC's
    reference inputs are the accelerations each period holds on average, (v(t_k+1) - v(t_k))
    / dt; a replaced reference without a jerk gets the secant of its acceleration."""
    track, traj = builtin_6mps
    racer = get_vehicle("racer")
    lqr = LQRController(racer)
    sim = Simulation(track, traj, racer, lqr)
    dt = lqr.dt_s
    for k in (0, 37, 250, 900):
        ref = sim.reference_at(k)
        t = k * dt
        secant = (traj.evaluate(t + dt, 2) - traj.evaluate(t, 2)) / dt
        np.testing.assert_allclose(ref.jerk_mps3, secant, atol=1e-9)
        np.testing.assert_allclose(ref.accel_mps2, traj.evaluate(t, 2), atol=1e-12)
        held = (traj.evaluate(t + dt, 1) - traj.evaluate(t, 1)) / dt
        np.testing.assert_allclose(sim._ref_inputs[k, :3], held, atol=1e-9)
        out = lqr.control(ref.state, ref)
        c, v, a = racer.drag_coefficient_kg_m / racer.mass_kg, ref.velocity_mps, ref.accel_mps2
        speed = np.linalg.norm(v)
        drag_rate = c * (speed * a + (v @ a) / speed * v) if speed > 0 else np.zeros(3)
        np.testing.assert_allclose(out.jerk_ff_mps3, ref.jerk_mps3 + drag_rate, atol=1e-9)
    late = sim.sampler.sample_jerk([traj.duration_s + 1.0])
    np.testing.assert_array_equal(late, np.zeros((1, 3)))
    rows = sim.outer_times_s.size
    p, v, a, psi, rate = sim.reference_rows(0, rows)
    sim.set_reference(p, v, a, psi, rate)
    j = sim.reference_jerk_rows(0, rows)
    np.testing.assert_allclose(j[:-1], (a[1:] - a[:-1]) / dt)
    with pytest.raises(ValueError, match="jerk"):
        sim.set_reference(p, v, a, psi, rate, np.zeros((rows, 2)))


def test_the_compiled_flat_state_is_the_euler_yaw() -> None:
    """The simulator's compiled yaw is euler_zyx_from_quat's, at any attitude (inverted, and
    within a milliradian of +-90 deg pitch, where only yaw - roll is defined), for
    unnormalised quaternions as well."""
    from trackdesigner.core.geometry.frames import euler_zyx_from_quat, quat_from_euler_zyx
    from trackdesigner.core.sim.simulation import _flat_state_into
    from trackdesigner.core.vehicle import dynamics as dyn

    rng = np.random.default_rng(5)
    quats = [rng.normal(size=4) for _ in range(200)]
    quats += [quat_from_euler_zyx(y, p, r) for y in (-3.0, 0.4, 2.9)
              for p in (-np.pi / 2 + 1e-3, -1.2, 0.0, np.pi / 2 - 1e-3)
              for r in (-3.1, 0.0, 1.0)]
    for q in quats:
        x = np.zeros(dyn.STATE_SIZE)
        x[:6] = rng.normal(size=6)
        x[dyn.QUAT:dyn.QUAT + 4] = q
        out = np.empty(7)
        _flat_state_into(x, out)
        want = euler_zyx_from_quat(np.asarray(q) / np.linalg.norm(q))[0]
        assert np.allclose(out[:6], x[:6])
        assert np.isclose(np.cos(out[6] - want), 1.0, atol=1e-9), (q, out[6], want)


def _two_gates(offset_y: float = 0.0) -> Track:
    from trackdesigner.core.track.model import Gate, StartPose

    return Track("two", (Gate((8.0, offset_y, 2.0)), Gate((16.0, offset_y, 2.0))),
                 start=StartPose((0.0, 0.0, 2.0), 0.0))


@pytest.mark.parametrize("case", ["calm", "noisy_gusty", "crash", "logged"])
def test_the_compiled_lqr_batches_fly_the_same_flight_as_stepping(case: str) -> None:
    """run() flies an LQR in compiled batches; stepping the same flight period by period
    (the designer's way) gives the same path, commands, referee and metrics, with noise and
    gusts (the same draws in the same order) and through a crash (it stops in the same
    period)."""
    racer = get_vehicle("racer")
    planned = _two_gates()
    traj = plan_trajectory(planned, timing=TimingSpec(speed_mps=6.0)).trajectory
    flown = _two_gates(0.7) if case == "crash" else planned  # the frame moved into the path
    cfg = SimConfig(log=case == "logged",
                    wind=WindConfig((1.0, -0.5, 0.0), 0.8 if case == "noisy_gusty" else 0.0),
                    noise=NoiseConfig(0.02, 0.05, 0.01) if case == "noisy_gusty"
                    else NoiseConfig())

    def sim() -> Simulation:
        return Simulation(flown, traj, racer, LQRController(racer), cfg,
                          np.random.default_rng(11))

    batched = sim().run()
    stepper = sim()
    while not stepper.done:
        stepper.step()
    stepped = stepper.result(0.0)
    assert batched.termination == stepped.termination
    if case == "crash":
        assert batched.termination.value == "crashed"
    assert batched.times_s.shape == stepped.times_s.shape
    assert np.array_equal(batched.commands, stepped.commands)
    m = batched.times_s.size
    assert np.array_equal(batched.metrics["lap_times_s"], stepped.metrics["lap_times_s"])
    assert batched.passage_times_s == stepped.passage_times_s
    for key in ("rmse_position_m", "max_position_error_m", "gates_passed", "crash_reason",
                "outcome", "max_tilt_deg" if case == "logged" else "sim_time_s"):
        assert batched.metrics[key] == stepped.metrics[key], key
    if case == "logged":
        assert np.array_equal(batched.states, stepped.states)
        assert np.array_equal(batched.inner_log, stepped.inner_log)
    assert m > 0


def test_a_flight_commanded_beyond_the_tilt_limit_stays_within_it() -> None:
    """An LQR built for the crazyflie without its tilt limit commands up to 80 deg on the
    built-in track at 14 m/s; the crazyflie (45 deg) flies within its limit, and says so;
    without the limit the same commands are flown at 70 deg."""
    import math
    from dataclasses import replace

    cf = get_vehicle("crazyflie")
    free = replace(cf, max_tilt_rad=math.pi)
    track = default_track()
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=14.0)).trajectory
    cfg = SimConfig(duration_s=3.0)
    limited = Simulation(track, traj, cf, LQRController(free), cfg).run().metrics
    assert limited["max_commanded_tilt_deg"] > 60.0  # measured 80
    assert limited["max_tilt_deg"] <= 45.0 + 1.0  # measured 45.7
    assert limited["tilt_limit_deg"] == pytest.approx(45.0)
    assert limited["tilt_limit_exceeded"] is False
    assert 0.0 <= limited["rotor_saturated_fraction"] <= 1.0
    assert limited["longest_rotor_saturation_s"] >= 0.0
    unlimited = Simulation(track, traj, free, LQRController(free), cfg).run().metrics
    assert unlimited["max_tilt_deg"] > 60.0  # measured 70
    assert unlimited["tilt_limit_deg"] is None and unlimited["tilt_limit_exceeded"] is False


def test_tilt_and_saturation_report_a_flight_beyond_the_limit() -> None:
    import math

    from trackdesigner.core.sim.simulation import longest_run, tilt_and_saturation

    times = np.arange(1, 11) * 0.001
    tilt = np.array([10.0, 20.0, 44.0, 45.5, 47.2, 46.0, 30.0, 20.0, 10.0, 5.0])
    saturated = np.array([0, 1, 1, 0, 1, 1, 1, 0, 0, 0], dtype=bool)
    commands = np.array([[9.81, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0]])
    m = tilt_and_saturation(times, tilt, saturated, commands, math.radians(45.0), 0.001)
    assert m["tilt_limit_exceeded"] is True and m["tilt_limit_deg"] == pytest.approx(45.0)
    assert m["max_tilt_time_s"] == pytest.approx(0.005)
    assert m["max_commanded_tilt_deg"] == pytest.approx(45.0)
    assert m["rotor_saturated_fraction"] == pytest.approx(0.5)
    assert m["longest_rotor_saturation_s"] == pytest.approx(0.003)
    within = tilt_and_saturation(times, np.minimum(tilt, 45.9), None, commands,
                                 math.radians(45.0), 0.001)  # within the 1 deg tolerance
    assert within["tilt_limit_exceeded"] is False
    assert within["rotor_saturated_fraction"] is None
    free = tilt_and_saturation(times, tilt, saturated, commands, math.pi, 0.001)
    assert free["tilt_limit_deg"] is None and free["tilt_limit_exceeded"] is False
    assert longest_run(np.zeros(3, dtype=bool)) == 0
