"""Randomised sweeps: the draws (reproducible, in range, the gates' floor), one run's record
(finished, crashed, plan_failed), the same records whichever backend ran them (in-process, a
process pool, a local Ray), the summary, the files (and nothing half-written) and the
``sweep`` command."""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from trackdesigner.app import sweep_report
from trackdesigner.app.flight import FlightSpec
from trackdesigner.app.sweep import (
    LSY_LEVEL2_GATE_YAW_DEG,
    MIN_OPENING_HEIGHT_M,
    Perturbation,
    SweepResult,
    SweepSpec,
    draw,
    perturbed_track,
    require_ray,
    run_one,
    run_sweep,
    summarize,
)
from trackdesigner.app.sweep_report import SWEEP_FILES, write_sweep
from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.frames import quat_from_euler_zyx
from trackdesigner.core.sim.disturbances import NoiseConfig, WindConfig
from trackdesigner.core.track.model import Gate, StartPose, Track
from trackdesigner.core.vehicle.params import get_vehicle
from trackdesigner.io.files import save_track

# Three gates 6 m apart: a run plans and flies in well under a second.
SHORT = Track("short", (Gate((6.0, 0.0, 1.5), name="A"), Gate((12.0, 2.0, 1.5), name="B"),
                        Gate((18.0, 0.0, 1.5), name="C")), start=StartPose((0.0, 0.0, 1.0)))
# Two narrow gates and a lot of noise on the LQR's state: most runs hit a frame.
NARROW = Track("narrow", (Gate((6.0, 0.0, 1.5), width_m=0.5, height_m=0.5),
                          Gate((12.0, 1.0, 1.5), width_m=0.5, height_m=0.5)),
               start=StartPose((0.0, 0.0, 1.0)))
WIND = WindConfig((2.0, 0.0, 0.5), gust_std_mps=1.0)
FLIGHT = FlightSpec(controller="mpc", wind=WIND, noise=NoiseConfig(0.02))
LEVEL2 = Perturbation.lsy_level2(mass_pct=10.0)


def spec_of(track: Track = SHORT, runs: int = 4, seed: int = 3,
            perturbation: Perturbation = LEVEL2, flight: FlightSpec = FLIGHT) -> SweepSpec:
    return SweepSpec(track, flight, runs=runs, seed=seed, perturbation=perturbation)


def reproducible(runs: Any) -> list[dict[str, Any]]:
    """The records without their wall time (the one field that is not reproducible)."""
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in runs]


@pytest.fixture(scope="module")
def serial() -> SweepResult:
    return run_sweep(spec_of(), workers=1)


# --- the draws --------------------------------------------------------------------------------

def test_a_draw_depends_only_on_the_seed_and_the_index() -> None:
    spec = spec_of()
    again = spec_of()  # another object, the same values
    assert draw(spec, 2) == draw(again, 2) == draw(spec, 2)
    assert draw(spec, 2) != draw(spec, 3)
    assert draw(spec, 2) != draw(spec_of(seed=4), 2)
    d2, d3 = draw(spec, 2), draw(spec, 3)
    assert d2.gate_offsets_m != d3.gate_offsets_m and d2.flight_seed != d3.flight_seed
    # the number of runs does not change a run's draw
    assert draw(spec_of(runs=50), 2) == d2


def test_draws_stay_in_their_ranges_and_fill_them() -> None:
    p = Perturbation(gate_xy_m=0.3, gate_z_m=0.2, gate_yaw_deg=10.0, mass_pct=20.0)
    spec = spec_of(perturbation=p)
    draws = [draw(spec, i) for i in range(200)]
    off = np.array([d.gate_offsets_m for d in draws])  # (200, 3 gates, 3)
    yaw = np.array([d.gate_yaw_deg for d in draws])
    mass = np.array([d.mass_factor for d in draws])
    assert np.abs(off[..., :2]).max() <= 0.3 and np.abs(off[..., :2]).max() > 0.29
    assert np.abs(off[..., 2]).max() <= 0.2 and np.abs(off[..., 2]).max() > 0.19
    assert np.abs(yaw).max() <= 10.0 and np.abs(yaw).max() > 9.8
    assert mass.min() >= 0.8 and mass.max() <= 1.2 and mass.max() - mass.min() > 0.35
    assert abs(off.mean()) < 0.02 and abs(mass.mean() - 1.0) < 0.02  # centred
    wind = np.array([d.wind_mps for d in draws])
    assert np.allclose(np.hypot(wind[:, 0], wind[:, 1]), 2.0)  # the speed kept
    assert np.allclose(wind[:, 2], 0.5)  # the vertical part kept
    azimuth = np.arctan2(wind[:, 1], wind[:, 0])
    assert azimuth.min() < -2.5 and azimuth.max() > 2.5  # every direction
    seeds = [d.flight_seed for d in draws]
    assert len(set(seeds)) == 200 and all(0 <= s < 2**31 - 1 for s in seeds)


def test_no_perturbation_leaves_the_track_and_the_mass_alone() -> None:
    spec = spec_of(perturbation=Perturbation(), flight=replace(FLIGHT, wind=WindConfig()))
    d = draw(spec, 7)
    assert all(o == (0.0, 0.0, 0.0) for o in d.gate_offsets_m) and set(d.gate_yaw_deg) == {0.0}
    assert d.mass_factor == 1.0 and d.wind_mps == (0.0, 0.0, 0.0)
    assert perturbed_track(SHORT, d) == SHORT


def test_a_perturbed_gate_moves_and_turns_about_the_vertical() -> None:
    turned = Gate((5.0, 1.0, 2.0), quat_from_euler_zyx(math.radians(30.0), 0.0, 0.0))
    track = Track("one", (turned, Gate((12.0, 0.0, 2.0))), start=StartPose((0.0, 0.0, 1.0)))
    spec = spec_of(track=track, perturbation=Perturbation(0.15, 0.1, LSY_LEVEL2_GATE_YAW_DEG))
    d = draw(spec, 0)
    moved = perturbed_track(track, d)
    assert moved.start == track.start
    for g0, g1, off, dyaw in zip(track.gates, moved.gates, d.gate_offsets_m, d.gate_yaw_deg,
                                 strict=True):
        assert np.allclose(np.array(g1.position) - g0.position, off)
        yaw0, pitch0, roll0 = g0.yaw_pitch_roll_deg
        yaw1, pitch1, roll1 = g1.yaw_pitch_roll_deg
        assert yaw1 == pytest.approx(yaw0 + dyaw, abs=1e-9)
        assert (pitch1, roll1) == pytest.approx((pitch0, roll0), abs=1e-9)
        assert g1.width_m == g0.width_m and g1.name == g0.name


def test_a_low_gate_is_never_pushed_below_its_floor() -> None:
    # floor of a level 1.5 m gate: its centre 0.75 m + 0.1 m above the ground
    at_floor = Gate((6.0, 0.0, 0.75 + MIN_OPENING_HEIGHT_M))
    below = Gate((12.0, 0.0, 0.5))  # already lower than the floor: never lower than it is
    track = Track("low", (at_floor, below), start=StartPose((0.0, 0.0, 1.0)))
    spec = spec_of(track=track, perturbation=Perturbation(gate_z_m=0.5))
    dz = np.array([[o[2] for o in draw(spec, i).gate_offsets_m] for i in range(100)])
    assert dz.min() >= -1e-12 and dz.max() > 0.4  # down is clipped, up is not
    assert (dz == 0.0).sum() > 20  # about half the draws pointed down


def test_bad_perturbations_and_specs_are_refused_naming_the_option() -> None:
    cases = [({"gate_xy_m": -0.1}, "--perturb-gates XY"),
             ({"gate_z_m": float("nan")}, "--perturb-gates Z"),
             ({"gate_yaw_deg": 500.0}, "--perturb-gates YAW_DEG"),
             ({"mass_pct": 60.0}, "--perturb-mass"),
             ({"gate_xy_m": "0.1"}, "--perturb-gates XY")]
    for kwargs, option in cases:
        with pytest.raises(InvalidOptionError, match=option):
            Perturbation(**kwargs)
    with pytest.raises(InvalidOptionError, match="--runs"):
        spec_of(runs=0)
    with pytest.raises(InvalidOptionError, match="--seed"):
        spec_of(seed=-1)
    with pytest.raises(InvalidOptionError, match="--backend"):
        run_sweep(spec_of(), backend="threads")
    with pytest.raises(InvalidOptionError, match="--workers"):
        run_sweep(spec_of(), workers=0)


def test_a_mass_range_the_vehicle_cannot_hover_with_is_refused_before_any_run() -> None:
    weak = replace(get_vehicle("racer"), name="weak",
                   max_rotor_speed_rad_s=get_vehicle("racer").max_rotor_speed_rad_s / 1.7)
    assert 1.0 < weak.thrust_to_weight < 1.4
    spec = SweepSpec(SHORT, FLIGHT, runs=2, perturbation=Perturbation(mass_pct=45.0),
                     vehicle=weak)
    with pytest.raises(InvalidOptionError, match=r"--perturb-mass .*weak"):
        run_sweep(spec, workers=1)


# --- one run ----------------------------------------------------------------------------------

def test_a_finished_run_records_its_draw_outcome_and_metrics(serial: SweepResult) -> None:
    r = serial.runs[0]
    assert r["index"] == 0 and r["outcome"] == "finished"
    assert r["draw"] == draw(spec_of(), 0).to_dict()
    assert r["gates_passed"] == r["gates_total"] == 3
    assert 0 < r["lap_time_s"] <= r["sim_time_s"]
    assert 0 < r["rmse_position_m"] <= r["max_position_error_m"] < 0.5
    assert r["crash_position_m"] is None and r["crash_reason"] is None
    json.dumps(list(serial.runs), allow_nan=False)  # plain JSON, no numpy types or NaN


def test_a_crashed_run_records_where_it_crashed() -> None:
    spec = SweepSpec(NARROW, FlightSpec(controller="lqr", noise=NoiseConfig(0.15)), runs=6,
                     seed=1, perturbation=Perturbation(0.1, 0.1, 5.0))
    crashed = [r for r in (run_one(spec, i) for i in range(6)) if r["outcome"] == "crashed"]
    assert crashed
    for r in crashed:
        assert r["crash_reason"] == "gate_frame" and r["lap_time_s"] is None
        gate = int(r["crash_detail"].rsplit(" ", 1)[1]) - 1  # "the frame of gate 2": 1-based
        centre = np.array(NARROW.gates[gate].position) + r["draw"]["gate_offsets_m"][gate]
        pos = np.array(r["crash_position_m"])
        assert pos.shape == (3,) and np.linalg.norm(pos - centre) < 0.6  # at that gate
        assert 0 < r["crash_time_s"] <= r["sim_time_s"]


def test_a_track_the_planner_refuses_is_a_failed_run_not_an_error() -> None:
    twins = Track("twins", (Gate((3.0, 0.0, 1.0)), Gate((3.0, 0.0, 1.0))))
    result = run_sweep(SweepSpec(twins, FLIGHT, runs=2, perturbation=Perturbation()),
                       workers=1)
    assert [r["outcome"] for r in result.runs] == ["plan_failed", "plan_failed"]
    assert "coincide" in result.runs[0]["message"]
    assert result.summary["crash_reasons"] == {"plan_failed": 2}
    assert result.summary["success_rate"] == 0.0


# --- the backends -----------------------------------------------------------------------------

def test_a_process_pool_gives_the_records_of_a_serial_run(serial: SweepResult) -> None:
    calls: list[tuple[int, int]] = []
    pooled = run_sweep(spec_of(), workers=2, progress=lambda d, t: calls.append((d, t)))
    assert [r["index"] for r in pooled.runs] == [0, 1, 2, 3]
    assert reproducible(pooled.runs) == reproducible(serial.runs)
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert pooled.workers == 2 and pooled.backend == "process"
    # and the records differ from run to run (the draws reach the flights)
    assert len({r["rmse_position_m"] for r in serial.runs}) == 4


def test_a_progress_callback_that_raises_abandons_the_sweep() -> None:
    seen: list[int] = []

    def stop(done: int, total: int) -> None:
        seen.append(done)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec_of(runs=3), workers=1, progress=stop)
    assert seen == [1]


def test_the_ray_backend_gives_the_records_of_the_process_backend(serial: SweepResult) -> None:
    on_ray = run_sweep(spec_of(), workers=2, backend="ray")
    assert on_ray.backend == "ray"
    assert reproducible(on_ray.runs) == reproducible(serial.runs)
    import ray

    assert not ray.is_initialized()  # the Ray it started is shut down


def test_without_ray_the_error_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray: ImportError
    with pytest.raises(InvalidOptionError, match=r'pip install "trackdesigner\[ray\]"'):
        require_ray()
    with pytest.raises(InvalidOptionError, match="pip install"):
        run_sweep(spec_of(), backend="ray")


# --- the summary ------------------------------------------------------------------------------

def record(index: int, outcome: str, lap: float | None = None,
           reason: str | None = None) -> dict[str, Any]:
    return {"index": index, "outcome": outcome, "lap_time_s": lap, "crash_reason": reason}


def test_the_summary_aggregates_the_runs() -> None:
    runs = [record(0, "finished", 10.0), record(1, "finished", 14.0),
            record(2, "finished", 12.0), record(3, "finished", 11.0),
            record(4, "finished", 13.0), record(5, "crashed", reason="gate_frame"),
            record(6, "crashed", reason="ground"), record(7, "crashed", reason="gate_frame"),
            record(8, "missed_gate"), record(9, "plan_failed")]
    s = summarize(runs, wall_time_s=4.0)
    assert s["runs"] == 10 and s["success_rate"] == 0.5
    assert s["lap_time_s"] == {"mean": 12.0, "p50": 12.0, "p90": pytest.approx(13.6)}
    assert s["crash_reasons"] == {"gate_frame": 2, "ground": 1, "missed_gate": 1,
                                  "plan_failed": 1}
    assert s["outcomes"] == {"finished": 5, "crashed": 3, "missed_gate": 1, "time_limit": 0,
                             "plan_failed": 1}
    assert s["wall_time_s"] == 4.0 and s["runs_per_s"] == 2.5


def test_a_summary_without_a_finished_run_has_no_lap_times() -> None:
    s = summarize([record(0, "time_limit"), record(1, "crashed", reason="obstacle")], 1.0)
    assert s["success_rate"] == 0.0
    assert s["lap_time_s"] == {"mean": None, "p50": None, "p90": None}
    assert s["crash_reasons"] == {"obstacle": 1, "time_limit": 1}
    json.dumps(s, allow_nan=False)


# --- the files --------------------------------------------------------------------------------

def test_the_files_hold_every_run(serial: SweepResult, tmp_path: Path) -> None:
    out = tmp_path / "deep" / "sweep"
    paths = write_sweep(out, spec_of(), serial)
    assert sorted(p.name for p in paths) == sorted(SWEEP_FILES)
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["spec"]["track"] == "short" and doc["spec"]["runs"] == 4
    assert doc["spec"]["perturbation"] == LEVEL2.to_dict()
    assert doc["spec"]["flight"]["controller"] == "mpc"
    assert doc["summary"] == json.loads(json.dumps(serial.summary))
    assert [r["index"] for r in doc["runs"]] == [0, 1, 2, 3]
    rows = list(csv.reader((out / "sweep.csv").read_text().splitlines()))
    assert rows[0][:2] == ["index", "outcome"] and "g2_dyaw_deg" in rows[0]
    assert len(rows) == 5 and all(len(r) == len(rows[0]) for r in rows)
    head = rows[0]
    assert float(rows[1][head.index("lap_time_s")]) == serial.runs[0]["lap_time_s"]
    assert float(rows[2][head.index("g1_dx_m")]) == serial.runs[1]["draw"]["gate_offsets_m"][1][0]
    page = (out / "report.html").read_text()
    assert page.count('src="data:image/png;base64,') == 3  # success, laps, crashes
    assert "short" in page and "Success rate by perturbation size" in page
    assert not list(out.glob(".*.tmp"))


def test_a_failed_render_writes_nothing(serial: SweepResult, tmp_path: Path,
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*_: Any) -> str:
        raise RuntimeError("no figures today")

    monkeypatch.setattr(sweep_report, "crash_figure", broken)
    with pytest.raises(RuntimeError):
        write_sweep(tmp_path / "out", spec_of(), serial)
    assert not (tmp_path / "out").exists()


def test_a_failed_write_leaves_the_previous_files_whole(serial: SweepResult, tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch
                                                        ) -> None:
    write_sweep(tmp_path, spec_of(), serial)
    before = {n: (tmp_path / n).read_bytes() for n in SWEEP_FILES}
    import trackdesigner.io.files as files

    real = files.os.replace

    def replace_fails_on_the_report(src: Any, dst: Any) -> None:
        if Path(dst).name == "report.html":
            raise OSError(28, "No space left on device")
        real(src, dst)

    monkeypatch.setattr(files.os, "replace", replace_fails_on_the_report)
    other = run_sweep(spec_of(runs=2, seed=9), workers=1)
    with pytest.raises(OSError, match=r"report\.html"):
        write_sweep(tmp_path, spec_of(runs=2, seed=9), other)
    assert (tmp_path / "report.html").read_bytes() == before["report.html"]
    assert json.loads((tmp_path / "sweep.json").read_text())["spec"]["seed"] == 9  # whole
    assert not [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_an_out_dir_that_is_a_file_is_refused(serial: SweepResult, tmp_path: Path) -> None:
    f = tmp_path / "taken"
    f.write_text("x")
    with pytest.raises(NotADirectoryError, match="taken"):
        write_sweep(f, spec_of(), serial)
    assert f.read_text() == "x"


# --- the command ------------------------------------------------------------------------------

def sweep_command(argv: list[str]) -> tuple[argparse.Namespace, Any]:
    from trackdesigner.cli.sweep import add_sweep_parser

    parser = argparse.ArgumentParser(prog="trackdesigner")
    add_sweep_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["sweep", *argv])
    return args, args.func


@pytest.fixture
def short_file(tmp_path: Path) -> str:
    path = tmp_path / "short.json"
    save_track(path, SHORT)
    return str(path)


def test_the_command_prints_the_summary_and_writes_the_files(
        short_file: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    args, func = sweep_command([short_file, "--runs", "3", "--workers", "1", "--seed", "3",
                                "--perturb-gates", f"0.15,0.1,{LSY_LEVEL2_GATE_YAW_DEG!r}",
                                "--perturb-mass", "10",
                                "--wind", "2,0,0.5,1", "--noise", "0.02", "--json",
                                "--out", str(out)])
    assert func(args) == 0
    s = json.loads(capsys.readouterr().out)
    assert {"runs", "success_rate", "lap_time_s", "crash_reasons", "wall_time_s",
            "runs_per_s"} <= set(s)
    assert s["runs"] == 3 and s["out"] == str(out)
    doc = json.loads((out / "sweep.json").read_text())
    # the command's runs are the app's: the same spec flown directly gives the same records
    assert reproducible(doc["runs"]) == reproducible(
        json.loads(json.dumps(run_sweep(spec_of(runs=3), workers=1).runs)))
    assert doc["spec"]["backend"] == "process" and doc["spec"]["workers"] == 1


def test_the_command_prints_a_human_summary(short_file: str,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    args, func = sweep_command([short_file, "--runs", "2", "--workers", "1"])
    assert func(args) == 0
    text = capsys.readouterr().out
    assert "success        2/2 finished (100.0 %)" in text and "runs/s" in text


@pytest.mark.parametrize(("argv", "message"), [
    (["--perturb-gates=-1,0,0"], "--perturb-gates XY"),
    (["--perturb-gates", "0,0,200"], "--perturb-gates YAW_DEG"),
    (["--perturb-mass", "80"], "--perturb-mass"),
    (["--ray-address", "auto"], "--ray-address is for --backend ray"),
])
def test_bad_values_are_usage_errors_naming_the_flag(short_file: str, argv: list[str],
                                                     message: str) -> None:
    from trackdesigner.cli.options import UsageError

    args, func = sweep_command([short_file, "--runs", "2", "--workers", "1", *argv])
    with pytest.raises(UsageError, match=message):
        func(args)


@pytest.mark.parametrize(("argv", "flag"), [
    (["--perturb-gates", "0.1,0.1"], "--perturb-gates"),
    (["--perturb-gates", "a,b,c"], "--perturb-gates"),
    (["--runs", "0"], "--runs"), (["--workers", "0"], "--workers"),
    (["--backend", "dask"], "--backend"),
])
def test_malformed_flags_exit_2_naming_the_flag(argv: list[str], flag: str,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        sweep_command(argv)
    assert exc.value.code == 2
    assert f"argument {flag}" in capsys.readouterr().err


def test_the_ray_backend_without_ray_is_a_usage_error(short_file: str,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    from trackdesigner.cli.options import UsageError

    monkeypatch.setitem(sys.modules, "ray", None)
    args, func = sweep_command([short_file, "--runs", "2", "--backend", "ray"])
    with pytest.raises(UsageError, match="pip install"):
        func(args)


def test_a_pass_that_one_mps_leaves_shallow_is_planned_faster_through() -> None:
    """A perturbed AlphaPilot course (run 12 of the robustness sweep): the first plan only
    touches the first gate's plane, the 1 m/s re-plan still goes only 0.19 m through it (less
    than the clearance), and the 2 m/s one goes through every gate; the MPC flew the first
    plan into a missed gate."""
    from trackdesigner.app.flight import clearance_for, plan_trajectory_for
    from trackdesigner.core.planning.clearance import passage_depths_m
    from trackdesigner.core.sim.disturbances import parse_noise, parse_wind
    from trackdesigner.core.track.model import with_effective_start
    from trackdesigner.io.files import load_track

    track = load_track(Path(__file__).resolve().parents[2] / "trackdesigner" / "data"
                       / "tracks" / "alphapilot_2019_final_challenge.json")
    flight = FlightSpec(vehicle="racer", wind=parse_wind("2,0,0,1"), noise=parse_noise("0.02"))
    spec = SweepSpec(track, flight, runs=100, perturbation=Perturbation.lsy_level2(10.0))
    moved = with_effective_start(perturbed_track(track, draw(spec, 12)))
    racer = get_vehicle("racer")
    clearance = clearance_for(racer)
    plan = plan_trajectory_for(moved, flight, racer.limits, clearance=clearance)
    assert plan.min_gate_speed_mps == 2.0
    assert passage_depths_m(moved, plan.trajectory).min() >= clearance.required_m
    assert plan.feasibility is not None and plan.feasibility.flyable


def test_a_race_line_does_not_stall_at_a_perturbed_gate() -> None:
    """lsy 2025/26 with level-2 gates (run 7 of a 10-run sweep): the race line once crawled
    through the first gate at 0.01 m/s along its axis (a lap of 10.5 s against 3.1 s) and the
    flight missed it. Every gate is now crossed at CROSSING_SPEED_MPS along its axis at
    least (within the penalty's tolerance)."""
    from trackdesigner.app.flight import plan_flight
    from trackdesigner.core.planning.race import CROSSING_SPEED_MPS
    from trackdesigner.io.files import load_track

    track = load_track(Path(__file__).resolve().parents[2] / "trackdesigner" / "data"
                       / "tracks" / "lsy_drone_racing_2025_26.json")
    flight = FlightSpec(vehicle="crazyflie", timing_mode="race", limit_margin=0.85,
                        race_gates="centre", mpc_horizon=50, mpc_rate_hz=100.0)
    spec = SweepSpec(track, flight, runs=10, perturbation=Perturbation.lsy_level2(10.0))
    plan = plan_flight(perturbed_track(track, draw(spec, 7)), flight)
    traj = plan.trajectory
    for k, gi in enumerate(plan.track.passages):
        gate = plan.track.gates[gi]
        along = (np.array(gate.rotation).T @ traj.evaluate(traj.gate_times_s[k], 1))[0]
        assert along >= 0.9 * CROSSING_SPEED_MPS, (k, along)
    assert traj.gate_times_s[-1] < 6.0
    # the gate-depth rules once left that start stuck (a 52 s lap: their masks were walls
    # L-BFGS could not see) and it was planned without them; they fade out smoothly now
    assert plan.race is not None and plan.race.margins is not None
    assert plan.race.margins.gate_depth is True


# --- crash reasons in words -------------------------------------------------------------------

def failed_runs(serial: SweepResult) -> list[dict[str, Any]]:
    """The serial sweep's runs, the first one crashed into gate B's frame and the second out
    of time."""
    crashed = {**serial.runs[0], "outcome": "crashed", "crash_reason": "gate_frame",
               "crash_detail": "the frame of B", "crash_position_m": [12.0, 2.0, 1.5],
               "crash_time_s": 2.0, "lap_time_s": None}
    slow = {**serial.runs[1], "outcome": "time_limit", "lap_time_s": None}
    return [crashed, slow, *serial.runs[2:]]


def test_the_report_says_what_happened_in_words(serial: SweepResult, tmp_path: Path) -> None:
    runs = failed_runs(serial)
    result = replace(serial, runs=tuple(runs), summary=summarize(runs, 1.0))
    write_sweep(tmp_path, spec_of(), result)
    page = (tmp_path / "report.html").read_text()
    assert "hit a gate&#x27;s frame 1" in page and "ran out of time 1" in page
    assert "<td>hit the frame of B</td>" in page
    assert "gate_frame" not in page and "time_limit" not in page
    doc = json.loads((tmp_path / "sweep.json").read_text())  # the JSON keeps the raw names
    assert doc["summary"]["crash_reasons"] == {"gate_frame": 1, "time_limit": 1}
    assert doc["runs"][0]["crash_reason"] == "gate_frame"


def test_the_printout_says_what_happened_in_words(capsys: pytest.CaptureFixture[str]) -> None:
    from trackdesigner.cli.sweep import print_sweep

    runs = [record(0, "finished", 10.0), record(1, "crashed", reason="gate_frame"),
            record(2, "crashed", reason="gate_frame"), record(3, "crashed", reason="ground"),
            record(4, "crashed", reason="out_of_bounds"), record(5, "missed_gate"),
            record(6, "plan_failed"), record(7, "crashed")]
    print_sweep(summarize(runs, 1.0), "process", 2)
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("failures"))
    assert line == ("failures       hit a gate's frame 2, hit the ground 1, missed a gate 1, "
                    "left the track's bounds 1, could not be planned 1, crashed (no reason "
                    "recorded) 1")  # in the JSON's order (by the raw names)


def test_lsy_level2_on_the_command_line_is_the_benchmarks_sweep() -> None:
    """``--perturb-gates lsy-level2`` is lsy's 0.2 rad exactly: the command line builds the
    SweepSpec that benchmarks/bench_robust_sweeps.py builds, so both draw the same runs."""
    import argparse

    from trackdesigner.app.flight import FlightSpec
    from trackdesigner.app.sweep import Perturbation, SweepSpec, draw
    from trackdesigner.cli.sweep import add_sweep_parser, sweep_spec_from_arguments
    from trackdesigner.core.sim.disturbances import parse_noise, parse_wind
    from trackdesigner.io.builtin import default_track

    parser = argparse.ArgumentParser()
    add_sweep_parser(parser.add_subparsers())
    cli = sweep_spec_from_arguments(parser.parse_args(
        ["sweep", "--vehicle", "racer", "--runs", "3", "--perturb-gates", "lsy-level2",
         "--perturb-mass", "10", "--wind", "2,0,0,1", "--noise", "0.02"]))
    bench = SweepSpec(default_track(), FlightSpec(
        vehicle="racer", controller="mpc", wind=parse_wind("2,0,0,1"),
        noise=parse_noise("0.02"), frame_border_m=None), runs=3, seed=0,
        perturbation=Perturbation.lsy_level2(mass_pct=10.0))
    assert cli.perturbation == bench.perturbation
    assert cli.perturbation.gate_yaw_deg == pytest.approx(np.degrees(0.2), abs=1e-12)
    assert cli.flight == bench.flight and cli.track == bench.track
    for i in range(3):
        assert draw(cli, i) == draw(bench, i)
    approx = sweep_spec_from_arguments(parser.parse_args(
        ["sweep", "--vehicle", "racer", "--runs", "3", "--perturb-gates", "0.15,0.1,11.5",
         "--perturb-mass", "10", "--wind", "2,0,0,1", "--noise", "0.02"]))
    assert draw(approx, 0).gate_offsets_m == draw(bench, 0).gate_offsets_m
    assert draw(approx, 0).gate_yaw_deg != draw(bench, 0).gate_yaw_deg  # another sweep
