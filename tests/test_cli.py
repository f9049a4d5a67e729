"""The command line, end to end in process."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from trackdesigner.cli import main
from trackdesigner.io.files import load_trajectory

DATA = Path(__file__).resolve().parent / "data"
SOLVE_KEYS = {"track", "segments", "lap_time_s", "max_speed_mps", "max_accel_mps2", "solve_ms",
              "feasible", "violations"}


def run_json(capsys: pytest.CaptureFixture[str], *args: str) -> dict:
    assert main(["solve", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_solve_builtin_json(capsys: pytest.CaptureFixture[str]) -> None:
    out = run_json(capsys)
    assert SOLVE_KEYS <= out.keys()
    assert out["track"] == "Lakeside 15" and out["segments"] == 16  # 15 and the brake
    assert out["feasible"] is True and out["violations"] == []
    assert out["solve_ms"] > 0 and out["lap_time_s"] > 0


@pytest.mark.parametrize(("name", "vehicle"), [("challenge_hard.yaml", "racer"),
                                             ("level2.toml", "crazyflie"),
                                             ("five-gate-loop.json", "racer")])
def test_solve_each_format(capsys: pytest.CaptureFixture[str], name: str, vehicle: str) -> None:
    out = run_json(capsys, str(DATA / name), "--speed", "2", "--vehicle", vehicle)
    assert out["segments"] >= 3 and out["flyable"] is True


@pytest.mark.parametrize("vehicle", ["cf21B_500", "cf2x"])
def test_solve_accepts_the_crazyflie_presets(capsys: pytest.CaptureFixture[str],
                                             vehicle: str) -> None:
    """--vehicle takes the lsy course's cf21B_500 and the classic cf2x (crazyflie's alias):
    the lsy 2025/26 course within the vehicle's limits."""
    track = Path(__file__).parents[1] / "trackdesigner/data/tracks/lsy_drone_racing_2025_26.json"
    out = run_json(capsys, str(track), "--vehicle", vehicle)
    assert out["flyable"] is True and out["feasible"] is True
    assert main(["solve", str(track), "--vehicle", "cf21b_500"]) == 2  # names are exact
    assert "cf21B_500" in capsys.readouterr().err


def test_solve_refuses_a_path_it_cannot_repair(capsys: pytest.CaptureFixture[str],
                                               tmp_path: Path) -> None:
    """The racer in the crazyflie's 0.4 m gates: no repair clears its 0.21 m; exit 3, the
    report printed, the message naming the contact and its segment, --out not written."""
    out_file = tmp_path / "t.json"
    code = main(["solve", str(DATA / "level2.toml"), "--speed", "2", "--json",
                 "--out", str(out_file)])
    captured = capsys.readouterr()
    assert code == 3
    report = json.loads(captured.out)
    assert report["flyable"] is False and report["feasible"] is False
    assert "not flyable" in captured.err and "in segment" in captured.err
    assert "not written" in captured.err and not out_file.exists()


def test_solve_options_and_outputs(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    out = run_json(capsys, "--optimize-time", "--lap-time", "40", "--degree", "7",
                   "--minimize", "jerk", "--within-opening", "--repeat", "3",
                   "--out", str(tmp_path / "t.json"))
    assert out["lap_time_s"] == pytest.approx(40.0)
    traj = load_trajectory(tmp_path / "t.json")
    assert traj.degree == 7 and traj.n_segments == out["segments"]
    run_json(capsys, "--out", str(tmp_path / "t.csv"))
    assert (tmp_path / "t.csv").read_text().startswith("Duration,x^0,")


def test_feasible_flag_stretches(capsys: pytest.CaptureFixture[str]) -> None:
    fast = run_json(capsys, "--speed", "15")
    assert fast["feasible"] is False and fast["violations"]
    assert {"kind", "t_start_s", "t_end_s", "segment", "worst", "limit"} <= \
        fast["violations"][0].keys()
    fixed = run_json(capsys, "--speed", "15", "--feasible")
    assert fixed["feasible"] is True and fixed["lap_time_s"] > fast["lap_time_s"]


@pytest.mark.parametrize("args,message", [
    (["/no/such/track.json"], "no such file"),
    ([str(DATA / "challenge_hard.yaml"), "--gate-library", "/nope.yaml"], "no such file"),
    (["--vehicle", "zeppelin"], "zeppelin"),
    (["--out", "/tmp/x.png"], ".png"),
    (["--degree", "9", "--out", "/tmp/x.csv"], "7"),
    (["--continuity", "snap"], "continuity"),
])
def test_errors_are_one_clear_line(capsys: pytest.CaptureFixture[str], args: list[str],
                                   message: str) -> None:
    assert main(["solve", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith(("error: ", "trackdesigner solve: error: ")) and message in err
    assert "Traceback" not in err and len(err.strip().splitlines()) <= 2


def test_bad_track_file_names_the_field(capsys: pytest.CaptureFixture[str],
                                        tmp_path: Path) -> None:
    doc = json.loads((DATA / "five-gate-loop.json").read_text())
    doc["gates"][2]["position"] = [0, "x", 0]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    assert main(["solve", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "gates[2].position[1]" in err and str(bad) in err


def test_failed_run_leaves_an_existing_output_untouched(capsys: pytest.CaptureFixture[str],
                                                        tmp_path: Path) -> None:
    out = tmp_path / "t.csv"
    out.write_text("precious")
    assert main(["solve", "--degree", "9", "--out", str(out)]) == 2
    assert out.read_text() == "precious"
    assert [p.name for p in tmp_path.iterdir()] == ["t.csv"]


def test_usage_errors_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["solve", "--speed", "-3"])
    assert info.value.code == 2
    with pytest.raises(SystemExit) as info:
        main(["solve", "--alpha", "5"])
    assert info.value.code == 2
    assert "--optimize-time" in capsys.readouterr().err


def test_convert_imports_to_track_json(capsys: pytest.CaptureFixture[str],
                                       tmp_path: Path) -> None:
    from trackdesigner.io.files import load_track

    out = tmp_path / "hard.json"
    assert main(["convert", str(DATA / "challenge_hard.yaml"), str(out)]) == 0
    assert "4 gates" in capsys.readouterr().out
    again = load_track(out)
    original = load_track(DATA / "challenge_hard.yaml")
    assert again.name == original.name and len(again.gates) == 4
    for a, b in zip(again.gates, original.gates, strict=True):
        assert a.position == pytest.approx(b.position)
        assert a.rotation == pytest.approx(b.rotation, abs=1e-9)
    assert main(["convert", str(DATA / "level2.toml"), str(tmp_path / "x.yaml")]) == 2


def test_unwritable_output_names_the_file(capsys: pytest.CaptureFixture[str],
                                          tmp_path: Path) -> None:
    target = tmp_path / "missing" / "t.json"
    assert main(["solve", "--out", str(target)]) == 2
    err = capsys.readouterr().err
    assert f"--out {target}: the directory {target.parent} does not exist" in err
    assert ".tmp" not in err


def test_solve_defaults_to_the_timing_within_the_limits(capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    out = run_json(capsys)
    wl = out["within_limits"]
    assert {"margin", "iterations", "converged", "reason", "lap_time_s", "constant_speed_mps",
            "constant_lap_time_s", "used_constant_speed", "feasible"} <= wl.keys()
    assert wl["feasible"] is True and wl["margin"] == pytest.approx(0.9)
    assert out["flight_time_s"] == pytest.approx(wl["lap_time_s"])  # (the durations' sum)
    assert wl["lap_time_s"] <= wl["constant_lap_time_s"]
    constant = run_json(capsys, "--speed", "8")
    assert "within_limits" not in constant
    assert out["lap_time_s"] < constant["lap_time_s"]


def test_within_limits_with_a_speed_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    try:
        code = main(["solve", "--within-limits", "--speed", "8"])
    except SystemExit as exc:  # refused by argparse, before any work
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert "--within-limits" in err and "Traceback" not in err


def test_solve_race_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """``solve --race``: the race line's summary, faster than the default timing's, written
    as trajectory@1; its options are refused without --race and --race with another
    timing."""
    track = str(DATA / "five-gate-loop.json")
    assert main(["solve", track, "--vehicle", "cpc", "--json"]) == 0
    slow = json.loads(capsys.readouterr().out)
    out = tmp_path / "race.json"
    assert main(["solve", track, "--vehicle", "cpc", "--race", "--pieces", "1", "--json",
                 "--out", str(out)]) == 0
    fast = json.loads(capsys.readouterr().out)
    assert fast["race"]["pieces_per_segment"] == 1 and fast["method"] == "race"
    assert fast["feasible"] and fast["lap_time_s"] < slow["lap_time_s"]
    traj = load_trajectory(out)
    assert abs(traj.gate_times_s[-1] - fast["lap_time_s"]) < 1e-9
    for args, words in ((["--pieces", "2"], "--pieces"), (["--pieces", "3"], "--pieces"),
                        (["--race-gates", "set"], "--race-gates"),
                        (["--race", "--speed", "5"], "--speed"),
                        (["--race", "--within-limits"], "--within-limits")):
        assert main(["solve", track, *args]) == 2
        assert words in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:  # argparse's own check of the value
        main(["solve", track, "--race", "--pieces", "0"])
    assert exc.value.code == 2 and "--pieces" in capsys.readouterr().err


def tall_gate_track(tmp_path: Path) -> Path:
    """five-gate-loop with Gate3's frame reaching 0.10 m into the ground (a 6 m opening at
    3 m: 3 - 3 - 0.1)."""
    doc = json.loads((DATA / "five-gate-loop.json").read_text())
    doc["gates"][2]["height"] = 6.0
    path = tmp_path / "tall.json"
    path.write_text(json.dumps(doc))
    return path


WARNING = "the frame of Gate3 reaches 0.10 m into the ground"


def test_solve_warns_of_a_frame_in_the_ground(capsys: pytest.CaptureFixture[str],
                                              tmp_path: Path) -> None:
    track = tall_gate_track(tmp_path)
    main(["solve", str(track), "--speed", "2", "--json"])
    assert json.loads(capsys.readouterr().out)["warnings"] == [WARNING]
    main(["solve", str(track), "--speed", "2"])
    assert f"warning        {WARNING}" in capsys.readouterr().out
    assert run_json(capsys)["warnings"] == []  # the built-in track's frames are clear


def test_convert_warns_of_a_frame_in_the_ground(capsys: pytest.CaptureFixture[str],
                                                tmp_path: Path) -> None:
    assert main(["convert", str(tall_gate_track(tmp_path)), str(tmp_path / "out.json")]) == 0
    assert f"warning: {WARNING}" in capsys.readouterr().out


def test_a_gate_below_the_ground_is_refused_naming_it(capsys: pytest.CaptureFixture[str],
                                                      tmp_path: Path) -> None:
    doc = json.loads((DATA / "five-gate-loop.json").read_text())
    doc["gates"][3]["position"][2] = -1
    bad = tmp_path / "low.json"
    bad.write_text(json.dumps(doc))
    for command in (["solve", str(bad)], ["convert", str(bad), str(tmp_path / "o.json")]):
        assert main(command) == 2
        err = capsys.readouterr().err
        assert "gates[3].position[2]" in err and "Gate4" in err and "below the ground" in err
        assert "got -1" in err
    assert not (tmp_path / "o.json").exists()
