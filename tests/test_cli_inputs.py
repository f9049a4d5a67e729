"""Every bad command-line input ends cleanly (exit 2, the option or path named, nothing
written), a failed flight is told by its exit code, and the small output fixes of issue 10."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from trackdesigner.cli import EXIT_FLIGHT_FAILED, main
from trackdesigner.core.sim.simulation import Termination, flight_outcome

DATA = Path(__file__).resolve().parent / "data"


def usage_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    """Run ``argv``; it must exit 2 (returned or raised by argparse) without a traceback."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    assert code == 2, argv
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize("command", ["simulate", "experiment"])
def test_a_negative_seed_is_refused_by_name(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                            command: str) -> None:
    extra = ["--out", str(tmp_path / "exp")] if command == "experiment" else []
    err = usage_error(capsys, [command, "--seed", "-1", *extra])
    assert "--seed" in err and "-1" in err
    assert not (tmp_path / "exp").exists()


@pytest.mark.parametrize("argv,needle", [
    (["simulate", "--wind", "3"], "--wind"),
    (["simulate", "--wind", "1,0,0,-1"], "gust_std"),
    (["simulate", "--noise", "a"], "--noise"),
    (["simulate", "--horizon", "500", "--controller", "mpc"], "--horizon"),
    (["simulate", "--rate", "0.5"], "--rate"),
    (["simulate", "--duration", "1e9"], "--duration"),
    (["simulate", "--speed", "0.05"], "--duration"),  # a 6,500 s flight: refused before it runs
    (["solve", "--opening-fraction", "2"], "--opening-fraction"),
    (["solve", "--speed", "1e9"], "--speed"),
    (["solve", "--gate-library", "lib.yaml"], "--gate-library"),
    (["solve", "--lap-time", "30"], "--optimize-time"),
    (["serve", "--host", "no.such.host.invalid"], "--host"),
])
def test_bad_options_are_named(capsys: pytest.CaptureFixture[str], argv: list[str],
                               needle: str) -> None:
    assert needle in usage_error(capsys, argv)


def test_lap_time_without_optimize_names_the_command(capsys: pytest.CaptureFixture[str]) -> None:
    err = usage_error(capsys, ["solve", "--lap-time", "30"])
    assert "trackdesigner solve: error: --alpha and --lap-time need --optimize-time" in err


def test_output_onto_a_directory_names_the_users_path(capsys: pytest.CaptureFixture[str],
                                                      tmp_path: Path) -> None:
    adir = tmp_path / "adir.json"
    adir.mkdir()
    err = usage_error(capsys, ["solve", "--out", str(adir)])
    assert f"--out {adir}: is a directory" in err and ".tmp" not in err
    err = usage_error(capsys, ["solve", "--out", str(tmp_path / "no" / "dir" / "x.json")])
    assert "does not exist" in err
    err = usage_error(capsys, ["convert", str(DATA / "five-gate-loop.json"), str(adir)])
    assert f"OUT {adir}: is a directory" in err
    afile = tmp_path / "afile"
    afile.write_text("precious")
    for argv in (["simulate", "--out", str(afile)], ["experiment", "--out", str(afile / "x")],
                 ["serve", "--data-dir", str(afile)]):
        assert str(afile) in usage_error(capsys, argv)
    assert afile.read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir.json", "afile"]
    assert list(adir.iterdir()) == []


def test_the_atomic_writer_names_the_target_not_its_temporary(tmp_path: Path) -> None:
    from trackdesigner.io.files import atomic_write_text

    adir = tmp_path / "adir.json"
    adir.mkdir()
    with pytest.raises(OSError) as info:
        atomic_write_text(adir, "x")
    assert info.value.filename == str(adir)
    assert list(tmp_path.iterdir()) == [adir] and list(adir.iterdir()) == []


def test_degree_3_alone_takes_the_highest_derivatives_it_has(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["solve", "--degree", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["segments"] == 16 and out["lap_time_s"] > 0  # 15 and the braking to a hover
    err = usage_error(capsys, ["solve", "--degree", "3", "--minimize", "snap"])
    assert "--minimize snap" in err and "--minimize acceleration" in err
    err = usage_error(capsys, ["solve", "--degree", "3", "--continuity", "acceleration"])
    assert "--continuity velocity" in err


def test_one_gate_is_not_gates(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    one = tmp_path / "one.json"
    one.write_text(json.dumps({"name": "one", "start": {"position": [0, 0, 1]},
                               "gates": [{"position": [5, 0, 1]}]}))
    assert main(["solve", str(one)]) == 0
    out = capsys.readouterr().out
    assert "1 gate, 1 passage, 2 segments\n" in out  # to the gate, and the braking after it
    assert main(["convert", str(one), str(tmp_path / "copy.json")]) == 0
    assert capsys.readouterr().out.strip().endswith("one, 1 gate")


def test_convert_writes_the_angles_as_read(capsys: pytest.CaptureFixture[str],
                                          tmp_path: Path) -> None:
    src = tmp_path / "t.json"
    src.write_text(json.dumps({"name": "t", "start": {"position": [0, 0, 0.1], "yaw_deg": 23.1},
                               "gates": [{"position": [1, 2, 3], "yaw_deg": 23.1,
                                          "pitch_deg": -5.3, "roll_deg": 1.7}]}))
    out = tmp_path / "out.json"
    assert main(["convert", str(src), str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["start"]["yaw_deg"] == 23.1
    g = doc["gates"][0]
    assert (g["yaw_deg"], g["pitch_deg"], g["roll_deg"]) == (23.1, -5.3, 1.7)
    assert "23.099999" not in out.read_text()


def test_flight_outcome_tells_a_missed_gate_from_a_time_limit() -> None:
    limit = Termination.TIME_LIMIT
    assert flight_outcome(limit, 2, [3.0, 6.0, 12.0], 10.0) == "time_limit"  # third not due
    assert flight_outcome(limit, 2, [3.0, 6.0, 9.0], 10.0) == "missed_gate"
    assert flight_outcome(limit, 2, [3.0, 6.0, 9.8], 10.0) == "time_limit"  # just due: slack
    assert flight_outcome(Termination.CRASHED, 0, [3.0], 1.0) == "crashed"
    assert flight_outcome(Termination.FINISHED, 1, [3.0], 4.0) == "finished"


def test_a_crashed_flight_exits_3_and_still_prints_json(capsys: pytest.CaptureFixture[str],
                                                        tmp_path: Path) -> None:
    # A 30 m/s cross wind the controller does not know blows the drone off the course.
    code = main(["simulate", "--wind", "0,30,0", "--duration", "8", "--json"])
    m = json.loads(capsys.readouterr().out)
    assert m["crashed"] and m["outcome"] == "crashed"
    assert code == EXIT_FLIGHT_FAILED == 3
    # Far beyond the racer's thrust at 25 m/s: it falls behind and misses the gates.
    code = main(["simulate", "--speed", "25", "--duration", "10", "--json"])
    m = json.loads(capsys.readouterr().out)
    assert m["outcome"] == "missed_gate" and code == 3
    assert main(["simulate", "--duration", "2", "--json"]) == 0  # cut short, nothing missed
    assert json.loads(capsys.readouterr().out)["outcome"] == "time_limit"


def test_the_live_status_names_the_derivative_and_separates_the_verdict() -> None:
    from trackdesigner.app.flight import FlightSpec, plan_flight
    from trackdesigner.io.builtin import default_track

    spec = FlightSpec()
    d = spec.to_dict()
    assert d["planner"]["minimize"] == "snap" and d["stretch_to_limits"] is False
    assert "feasible" not in d  # the verdict comes from the plan, not the request
    plan = plan_flight(default_track(), spec)
    assert plan.feasibility is not None and plan.feasibility.feasible is True


def test_the_test_client_imports_without_a_deprecation_warning() -> None:
    proc = subprocess.run([sys.executable, "-W", "error", "-c", "import fastapi.testclient"],
                          capture_output=True, text=True, check=False,
                          env={**os.environ, "PYTHONWARNINGS": "error"})
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_a_crash_says_what_was_hit(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["simulate", "--wind", "0,30,0", "--duration", "8", "--json"])
    m = json.loads(capsys.readouterr().out)
    assert code == 3 and m["crash_reason"] == "out_of_bounds"
    assert m["crash_detail"] == "the track's bounds"
    main(["simulate", "--wind", "0,30,0", "--duration", "8"])
    text = capsys.readouterr().out
    assert "CRASHED: left the track's bounds" in text
    assert "out_of_bounds" not in text  # the JSON's raw name, not the printout's words


@pytest.mark.parametrize("command", ["solve", "simulate"])
def test_a_limit_margin_too_low_to_hover_names_the_flag(capsys: pytest.CaptureFixture[str],
                                                        command: str) -> None:
    err = usage_error(capsys, [command, "--limit-margin", "0.2", "--vehicle", "crazyflie"])
    assert "--limit-margin 0.2" in err and "could not hover" in err
    assert "limit_margin" not in err.replace("--limit-margin", "")


def test_an_unreachable_lap_time_names_the_users_value(capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    """With the hover, the optimiser's total is the lap plus the braking; the error must name
    the lap asked for, not that total."""
    err = usage_error(capsys, ["solve", "--optimize-time", "--lap-time", "0.001"])
    assert "lap time 0.001 s" in err and "15 segments" in err and "braking" in err


# --- input mistakes caught on reading, and the advice after planning (issue 23) -------------

def loop_doc(**changes: object) -> dict[str, object]:
    """The five-gate loop as an open, one-lap track (gates at z 1, 2, 3, 3, 2 m)."""
    doc = json.loads((DATA / "five-gate-loop.json").read_text())
    doc.update(closed=False, laps=1, **changes)
    return doc


def write(tmp_path: Path, name: str, doc: object) -> str:
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return str(path)


def test_a_ceiling_below_a_gate_is_refused_on_reading(capsys: pytest.CaptureFixture[str],
                                                      tmp_path: Path) -> None:
    track = write(tmp_path, "low.json", loop_doc(arena={"lower": [-10, -10, 0],
                                                        "upper": [10, 10, 2.5]}))
    err = usage_error(capsys, ["solve", track])
    assert ("error: gates[2].position[2]: the centre of Gate3 (gate 3) is at z = 3.00 m, above "
            "the arena's ceiling (arena.upper[2] = 2.50 m): a flight through it leaves the "
            "arena; lower Gate3 to at most 2.00 m or raise the arena's ceiling to at least "
            "3.50 m") in err
    assert f"(while reading the track file {track})" in err


@pytest.mark.parametrize("command", ["solve", "simulate"])
def test_a_gate_inside_a_pole_is_refused_on_reading(capsys: pytest.CaptureFixture[str],
                                                    tmp_path: Path, command: str) -> None:
    track = write(tmp_path, "pole.json", loop_doc(obstacles=[
        {"kind": "pole", "position": [6.0, 4.0, 5.0], "radius": 0.3}]))
    err = usage_error(capsys, [command, track])
    assert ("error: gates[2].position: Gate3 (gate 3) is blocked: its opening's centre is inside "
            "the pole obstacles[0] (at x 6.00, y 4.00 m, radius 0.30 m, top 5.00 m), so no "
            "drone can pass it; move the gate or the obstacle") in err


def test_a_json_track_saved_as_yaml_is_read_as_json(capsys: pytest.CaptureFixture[str],
                                                    tmp_path: Path) -> None:
    track = write(tmp_path, "loop.yaml", loop_doc())
    assert main(["solve", track, "--speed", "5", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["gates"] == 5


def test_a_toml_saved_as_json_is_named_with_the_rename(capsys: pytest.CaptureFixture[str],
                                                       tmp_path: Path) -> None:
    (tmp_path / "level2.json").write_bytes((DATA / "level2.toml").read_bytes())
    err = usage_error(capsys, ["solve", str(tmp_path / "level2.json")])
    assert (f"error: {tmp_path / 'level2.json'}: holds an lsy_drone_racing level (TOML), not a "
            f"trackdesigner track (JSON) as its suffix says; rename it to .toml") in err


def test_a_yaml_without_its_library_says_why_the_library_is_looked_for(
        capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    (tmp_path / "c.yaml").write_text("gates: [")
    err = usage_error(capsys, ["solve", str(tmp_path / "c.yaml")])
    assert (f"error: {tmp_path / 'nominal_gate_locations.yaml'}: no such file: "
            f"{tmp_path / 'c.yaml'} is read as a FlightGoggles challenge (by its suffix), which "
            f"needs its gate library") in err and "--gate-library FILE" in err


def test_coincident_passages_name_both_gates_and_the_file(capsys: pytest.CaptureFixture[str],
                                                          tmp_path: Path) -> None:
    doc = loop_doc()
    gates = doc["gates"]
    assert isinstance(gates, list)
    gates.insert(4, dict(gates[3], name="Gate4b"))
    track = write(tmp_path, "twins.json", doc)
    err = usage_error(capsys, ["solve", track])
    assert ("error: passages 4 and 5, Gate4 (gate 4) and Gate4b (gate 5), coincide (closer than "
            "0.001 m)") in err
    assert f"(while planning the track file {track})" in err


WALL = {"lower": [-10.0, -7.05, 0.0], "upper": [10.0, 10.0, 5.0]}  # Gate5 is at y = -7


def test_leaving_the_arena_names_the_gates_and_the_wall(capsys: pytest.CaptureFixture[str],
                                                        tmp_path: Path) -> None:
    track = write(tmp_path, "wall.json", loop_doc(arena=WALL))
    assert main(["solve", track]) == EXIT_FLIGHT_FAILED
    err = capsys.readouterr().err
    assert "the planned path is not flyable, even repaired: it leaves the arena by" in err
    assert ("Gate5 (gate 5) away from the arena's wall at y = -7.05 m (arena.lower[1]) or move "
            "the wall out") in err
    assert "raise the gates" not in err


def test_simulate_says_solve_refuses_the_plan_it_flies(capsys: pytest.CaptureFixture[str],
                                                       tmp_path: Path) -> None:
    """simulate flies a plan solve refuses (the flight shows what it hits) but says so first,
    in solve's words, and lists it in the warnings; the exit code stays the flight's."""
    track = write(tmp_path, "wall.json", loop_doc(arena=WALL))
    assert main(["solve", track]) == EXIT_FLIGHT_FAILED
    refused = capsys.readouterr().err.strip().removeprefix("trackdesigner solve: ")
    code = main(["simulate", track, "--json"])
    out = capsys.readouterr()
    metrics = json.loads(out.out)
    assert (f"trackdesigner simulate: warning: {refused}; flying it anyway (solve refuses it)"
            in out.err)
    assert metrics["warnings"][0] == refused
    assert code == (EXIT_FLIGHT_FAILED if metrics["outcome"] in ("crashed", "missed_gate")
                    else 0)
