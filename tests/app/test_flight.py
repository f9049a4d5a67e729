"""The one flight factory: the CLI, the REST API and the designer set up the same flight for
the same spec, and every default comes from one place."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import pytest

from trackdesigner.app.flight import (
    MAX_FLIGHT_S,
    FlightSpec,
    Plan,
    build_controller,
    checked,
    clearance_for,
    drone_radius_m,
    flight_duration_s,
    new_simulation,
    plan_flight,
    plan_trajectory_for,
    sim_config,
)
from trackdesigner.cli import build_parser
from trackdesigner.cli.options import flight_spec, planning_spec
from trackdesigner.core.control.lqr import LQR_RATE_HZ, LQRController
from trackdesigner.core.control.mpc import MPCConfig, MPCController
from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.planning.minsnap import PlannerOptions
from trackdesigner.core.planning.pipeline import DEFAULT_SPEED_MPS
from trackdesigner.core.sim.disturbances import NoiseConfig, WindConfig
from trackdesigner.core.sim.referee import RaceConfig
from trackdesigner.core.sim.simulation import SimConfig
from trackdesigner.core.track.model import Track
from trackdesigner.core.vehicle.params import PRESETS, get_vehicle
from trackdesigner.io.formats.track_json import track_from_dict
from trackdesigner.server.api.sim_schemas import LiveRequest, SimulationRequest

SHORT: dict[str, Any] = {
    "name": "short", "start": {"position": [0.0, 0.0, 1.0], "yaw_deg": 0.0},
    "gates": [{"name": "A", "position": [6.0, 0.0, 1.5], "yaw_deg": 0.0},
              {"name": "B", "position": [12.0, 2.0, 1.5], "yaw_deg": 0.0}]}
GET_LIVE_KEYS = {"controller", "speed", "vehicle", "wind", "seed", "drag_compensation",
                 "disturbance_observer", "ilc",
                 "stretch_to_limits", "planner", "optimize", "alpha", "lap_time_s",
                 "mpc_horizon", "mpc_rate_hz", "timing", "limit_margin", "pieces"}


@pytest.fixture(scope="module")
def track() -> Track:
    return track_from_dict(SHORT)


def cli_spec(*argv: str) -> FlightSpec:
    """The spec ``trackdesigner simulate ARGV`` flies."""
    args = build_parser().parse_args(["simulate", *argv])
    return flight_spec(args, args.controller)


def test_the_defaults_come_from_their_modules() -> None:
    spec = FlightSpec()
    assert spec.mpc_horizon == MPCConfig.horizon and spec.mpc_rate_hz == MPCConfig.rate_hz
    assert spec.lqr_rate_hz == LQR_RATE_HZ
    assert spec.speed_mps == DEFAULT_SPEED_MPS
    assert spec.frame_border_m == RaceConfig.frame_border_m
    assert spec.wind == WindConfig() and spec.noise == NoiseConfig()
    # The planner's defaults, but a flight brakes to a hover after its last passage.
    assert spec.planner == PlannerOptions(hover=True) and spec.duration_s is None


def test_the_cli_and_rest_defaults_are_the_same_spec() -> None:
    rest = SimulationRequest().to_spec()
    assert cli_spec("--controller", "mpc") == rest == LiveRequest().to_spec() == FlightSpec()
    assert cli_spec("--controller", "lqr") == SimulationRequest(controller="lqr").to_spec()
    solve = build_parser().parse_args(["solve"])
    assert planning_spec(solve) == FlightSpec()


@pytest.mark.parametrize("controller", ["lqr", "mpc"])
def test_cli_and_rest_build_the_same_flight(track: Track, controller: str) -> None:
    wind = WindConfig((1.0, 0.0, 0.0), 0.5, 2.0)
    cli = cli_spec("--controller", controller, "--speed", "4", "--wind", "1,0,0,0.5,2",
                   "--seed", "7", "--no-drag-compensation", "--no-disturbance-observer")
    rest = SimulationRequest.model_validate(
        {"controller": controller, "speed": 4.0, "seed": 7, "drag_compensation": False,
         "disturbance_observer": False,
         "wind": {"mean": [1.0, 0.0, 0.0], "gust_std": 0.5, "tau": 2.0}}).to_spec()
    assert cli == rest and cli.wind == wind
    a, b = new_simulation(plan_flight(track, cli)), new_simulation(plan_flight(track, rest))
    for sim in (a, b):
        assert sim.controller.dt_s == pytest.approx(
            1.0 / (LQR_RATE_HZ if controller == "lqr" else MPCConfig.rate_hz))
        assert sim.controller.horizon_steps == (0 if controller == "lqr" else MPCConfig.horizon)
        assert sim.config.race.drone_radius_m == 2.0 * get_vehicle("racer").arm_length_m
        assert sim.config.wind == wind and sim.config.noise == NoiseConfig()
        assert sim.duration_s == pytest.approx(sim.traj.duration_s + SimConfig.extra_time_s)
    assert type(a.controller) is type(b.controller)
    assert a.controller.observer is None and b.controller.observer is None
    assert a.config == b.config and a.n_outer_max == b.n_outer_max
    assert new_simulation(plan_flight(track, FlightSpec(controller=controller))
                          ).controller.observer is not None  # on by default


def test_the_cli_options_map_onto_the_spec() -> None:
    spec = cli_spec("--controller", "mpc", "--rate", "100", "--horizon", "30", "--noise",
                    "0.01,0.02", "--duration", "12", "--frame-border", "0.2", "--feasible",
                    "--optimize-time", "--lap-time", "30", "--degree", "7", "--within-opening")
    assert (spec.lqr_rate_hz, spec.mpc_rate_hz, spec.mpc_horizon) == (100.0, 100.0, 30)
    assert spec.noise == NoiseConfig(0.01, 0.02)
    assert (spec.duration_s, spec.frame_border_m, spec.feasible) == (12.0, 0.2, True)
    assert (spec.optimize, spec.lap_time_s, spec.alpha) == (True, 30.0, None)
    assert spec.planner.degree == 7 and spec.planner.within_opening
    paper = cli_spec("--paper", "--rate", "100", "--horizon", "30")
    assert (paper.mpc_horizon, paper.mpc_rate_hz) == (MPCConfig.horizon, MPCConfig.rate_hz)
    assert paper.lqr_rate_hz == 100.0  # --paper is the MPC's set-up only
    config = sim_config(spec, get_vehicle("racer"))
    assert config.duration_s == 12.0 and config.race.frame_border_m == 0.2
    assert config.noise == spec.noise and config.log


def test_build_controller(track: Track) -> None:
    v = get_vehicle("racer")
    lqr = build_controller(v, FlightSpec(controller="lqr", lqr_rate_hz=100.0))
    assert isinstance(lqr, LQRController) and lqr.dt_s == pytest.approx(0.01)
    mpc = build_controller(v, FlightSpec(mpc_horizon=15, mpc_rate_hz=25.0))
    assert isinstance(mpc, MPCController) and mpc.horizon_steps == 15
    assert mpc.dt_s == pytest.approx(0.04)
    with pytest.raises(InvalidOptionError, match="unknown controller"):
        build_controller(v, FlightSpec(controller="pid"))


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_the_drone_radius_is_two_arm_lengths(name: str) -> None:
    v = get_vehicle(name)
    assert drone_radius_m(v) == 2.0 * v.arm_length_m
    assert sim_config(FlightSpec(), v).race.drone_radius_m == drone_radius_m(v)


def test_checked_adds_the_feasibility_once(track: Track) -> None:
    spec = FlightSpec(speed_mps=4.0, timing_mode="speed")
    v = get_vehicle(spec.vehicle)
    plan = plan_flight(track, spec, check=False)
    assert isinstance(plan, Plan) and plan.feasibility is None
    full = checked(plan)
    assert full.feasibility is not None and checked(full) is full
    result = plan_trajectory_for(track, spec, v.limits, check=False)
    assert result.feasibility is None
    assert checked(result, v.limits, track=track,
                   clearance=clearance_for(v)).feasibility == full.feasibility
    with pytest.raises(TypeError):
        checked(result, v.limits)  # a PlanResult needs the track too
    # --feasible needs the check to stretch the timing, whatever ``check`` says
    assert plan_flight(track, replace(spec, feasible=True), check=False).feasibility is not None


def test_the_flight_length_limit(track: Track) -> None:
    slow = FlightSpec(speed_mps=0.05, timing_mode="speed")
    with pytest.raises(InvalidOptionError, match=f"at most {MAX_FLIGHT_S:.0f} s"):
        plan_flight(track, slow)
    plan = plan_flight(track, slow, max_flight_s=None)
    assert flight_duration_s(slow, plan.trajectory) > MAX_FLIGHT_S
    cut = replace(slow, duration_s=10.0)
    assert plan_flight(track, cut).spec.duration_s == 10.0  # the time limit counts, not the lap
    assert new_simulation(plan_flight(track, cut), log_flight=False).duration_s == 10.0


def test_to_dict_keeps_the_live_keys() -> None:
    d = FlightSpec().to_dict()
    assert set(d) == GET_LIVE_KEYS
    assert set(d["planner"]) == {"degree", "minimize", "within_opening", "yaw", "hover"}


def test_a_change_of_any_flight_setting_restarts_the_flight() -> None:
    base = FlightSpec()
    for change in ({"lqr_rate_hz": 100.0}, {"noise": NoiseConfig(0.01)}, {"duration_s": 5.0},
                   {"frame_border_m": 0.2}, {"mpc_horizon": 12}, {"seed": 1}):
        assert replace(base, **change).flight_key() != base.flight_key(), change
    assert replace(base, speed_mps=5.0).flight_key() == base.flight_key()


@pytest.mark.parametrize("controller", ["lqr", "mpc"])
def test_the_disturbance_observer_holds_the_line_in_a_steady_wind(track: Track,
                                                                  controller: str) -> None:
    """A 3 m/s cross wind the drag compensation does not know: the offset-free controllers
    track the plan at least twice as closely as the paper's."""
    wind = WindConfig((0.0, 3.0, 0.0), 0.0, 2.0)
    rmse = {}
    for observer in (False, True):
        spec = FlightSpec(controller=controller, wind=wind, disturbance_observer=observer)
        m = new_simulation(plan_flight(track, spec), log_flight=False).run().metrics
        assert m["outcome"] == "finished", m
        rmse[observer] = m["rmse_position_m"]
    assert rmse[True] < 0.5 * rmse[False], rmse
