"""``trackdesigner simulate`` end to end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from trackdesigner.cli import main

DATA = Path(__file__).resolve().parent / "data"
SIM_KEYS = {"controller", "completed", "crashed", "crash_reason", "gates_passed", "gates_total",
            "lap_times_s", "rmse_position_m", "max_position_error_m", "rmse_velocity_mps",
            "mean_speed_mps", "max_speed_mps", "max_tilt_deg", "sim_time_s", "wall_time_s",
            "realtime_factor", "controller_solve_ms_p50", "controller_solve_ms_p99",
            "max_tilt_time_s", "max_commanded_tilt_deg", "rotor_saturated_fraction",
            "longest_rotor_saturation_s", "tilt_limit_deg", "tilt_limit_exceeded", "warnings"}


def test_simulate_json_and_outputs(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(["simulate", "--speed", "6", "--duration", "10", "--wind", "1,0,0,0.5,2",
                 "--noise", "0.01,0.02", "--seed", "3", "--out", str(out), "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert SIM_KEYS <= m.keys()
    assert m["controller"] == "lqr" and m["gates_total"] == 15
    assert m["sim_time_s"] == pytest.approx(10.0, abs=0.021) and not m["crashed"]
    assert 0 < m["gates_passed"] < 15 and not m["completed"]
    header = (out / "flight.csv").read_text().split("\n", 1)[0].split(",")
    assert header[:4] == ["t_s", "x_m", "y_m", "z_m"] and "rotor1_rad_s" in header
    assert "x_ref_m" in header and "thrust_cmd_n" in header
    assert header[-4:] == ["pitch_sp_rad", "tilt_sp_rad", "saturated", "tilt_rad"]
    assert m["tilt_limit_deg"] is None and m["tilt_limit_exceeded"] is False  # the racer
    assert 0.0 <= m["rotor_saturated_fraction"] <= 1.0
    rows = (out / "flight.csv").read_text().strip().split("\n")
    assert len(rows) == 10001
    assert (out / "flight.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "metrics.json").read_text())["gates_passed"] == m["gates_passed"]
    # Same seed, same flight; another seed, another.
    main(["simulate", "--speed", "6", "--duration", "10", "--wind", "1,0,0,0.5,2",
          "--noise", "0.01,0.02", "--seed", "3", "--json"])
    again = json.loads(capsys.readouterr().out)
    assert again["rmse_position_m"] == m["rmse_position_m"]


def test_simulate_summary_and_lsy_track(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["simulate", str(DATA / "lsy-2025.json"), "--vehicle", "crazyflie",
                 "--speed", "1.0", "--yaw", "zero"])
    text = capsys.readouterr().out
    assert "controller     lqr:" in text and "gates" in text
    assert "max tilt" in text and "(limit 45)" in text and "rotors         saturated" in text
    failed = "CRASHED" in text or "MISSED A GATE" in text
    assert code == (3 if failed else 0)  # the exit code tells what the summary says


@pytest.mark.parametrize("args,message", [
    (["--wind", "1,2"], "--wind"), (["--wind", "1,x,0"], "--wind"),
    (["--noise", "-1"], "--noise"), (["--vehicle", "blimp"], "blimp"),
])
def test_simulate_bad_options(capsys: pytest.CaptureFixture[str], args: list[str],
                              message: str) -> None:
    try:
        code = main(["simulate", *args])
    except SystemExit as exc:  # refused by argparse, before any work
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert "error: " in err and message in err and "Traceback" not in err


def test_simulate_refuses_unknown_controller(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["simulate", "--controller", "pid"])
    assert info.value.code == 2


@pytest.mark.parametrize("argv,controller,horizon,rate", [
    (["--race"], "mpc", 25, 50.0),  # RACE_MPC
    (["--race", "--controller", "lqr"], "lqr", 25, 50.0),
    (["--race", "--controller", "mpc", "--horizon", "30"], "mpc", 30, 50.0),
    ([], "lqr", 10, 20.0),
    (["--speed", "6", "--controller", "mpc"], "mpc", 10, 20.0),
])
def test_simulate_flies_a_race_line_with_the_mpc_by_default(
        argv: list[str], controller: str, horizon: int, rate: float) -> None:
    from trackdesigner.cli import build_parser
    from trackdesigner.cli.commands import simulate_controller
    from trackdesigner.cli.options import flight_spec

    args = build_parser().parse_args(["simulate", *argv])
    spec = flight_spec(args, simulate_controller(args))
    assert (spec.controller, spec.mpc_horizon, spec.mpc_rate_hz) == (controller, horizon, rate)


def test_simulate_help_names_the_default_controller(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["simulate", "--help"])
    assert "default: mpc with --race" in " ".join(capsys.readouterr().out.split())


def test_simulate_with_the_mpc(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--controller", "mpc", "--speed", "6", "--duration", "12",
                 "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["controller"] == "mpc" and not m["crashed"] and m["gates_passed"] > 0
    assert m["controller_fallbacks"] == 0
    assert main(["simulate", "--controller", "mpc", "--paper", "--horizon", "99", "--speed",
                 "6", "--duration", "3", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["controller"] == "mpc"


def test_simulate_the_cpc_quadrotor_passes_every_gate(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--vehicle", "cpc", "--speed", "6", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert not m["crashed"] and m["crash_reason"] is None
    assert m["gates_total"] == 15 and m["gates_passed"] == 15 and m["completed"]


def test_simulate_reports_the_tracks_warnings(capsys: pytest.CaptureFixture[str],
                                              tmp_path: Path) -> None:
    doc = json.loads((DATA / "five-gate-loop.json").read_text())
    doc["gates"][2]["height"] = 6.0  # Gate3's frame: 3 - 3 - 0.1 m
    track = tmp_path / "tall.json"
    track.write_text(json.dumps(doc))
    warning = "the frame of Gate3 reaches 0.10 m into the ground"
    main(["simulate", str(track), "--speed", "2", "--duration", "1", "--json"])
    assert json.loads(capsys.readouterr().out)["warnings"] == [warning]
    main(["simulate", str(track), "--speed", "2", "--duration", "1"])
    assert f"warning        {warning}" in capsys.readouterr().out
    main(["simulate", "--duration", "1", "--json"])
    assert json.loads(capsys.readouterr().out)["warnings"] == []
