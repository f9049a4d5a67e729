"""File access: loading by suffix, clear errors for bad files, atomic writes, saving."""

from __future__ import annotations

import json
import os
import shutil
import stat
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from trackdesigner.core.errors import InvalidOptionError, InvalidTrackError, InvalidTrajectoryError
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.io import files
from trackdesigner.io.files import (
    MAX_FILE_BYTES,
    atomic_write_text,
    load_track,
    load_trajectory,
    save_track,
    save_trajectory,
    track_schema,
)

DATA = Path(__file__).resolve().parent / "data"


def trajectory(degree: int = 7) -> Trajectory:
    rng = np.random.default_rng(0)
    durations = rng.uniform(0.5, 2.0, 3)
    return Trajectory(durations, rng.normal(size=(3, 3, degree + 1)), np.cumsum(durations)[:2],
                      rng.normal(size=(3, degree + 1)), 4.5)


def leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(".tmp"))


@pytest.mark.parametrize(("name", "gates", "track_name"), [
    ("five-gate-loop.json", 5, "five-gate-loop"),
    ("flightgoggles-hard.json", 4, "flightgoggles-hard"),
    ("challenge_hard.yaml", 4, "Challenge Hard"),
    ("level2.toml", 4, "level2"),
    ("lsy-2025.json", 4, "lsy-2025"),
])
def test_load_samples(name: str, gates: int, track_name: str) -> None:
    track = load_track(DATA / name)
    assert (len(track.gates), track.name) == (gates, track_name)


def test_yaml_with_explicit_and_missing_gate_library(tmp_path: Path) -> None:
    shutil.copy(DATA / "challenge_hard.yaml", tmp_path / "c.yml")
    with pytest.raises(InvalidTrackError, match=r"nominal_gate_locations\.yaml: no such file"):
        load_track(tmp_path / "c.yml")
    lib = tmp_path / "elsewhere" / "gates.yaml"
    lib.parent.mkdir()
    shutil.copy(DATA / "nominal_gate_locations.yaml", lib)
    assert load_track(tmp_path / "c.yml", gate_library=lib).gates[0].name == "Gate2"


@pytest.mark.parametrize("name", ["track.txt", "track", "track.json.bak", "t.YAM"])
def test_unknown_suffix(tmp_path: Path, name: str) -> None:
    (tmp_path / name).write_text("{}")
    with pytest.raises(InvalidTrackError, match=r"unsupported file name suffix.*\.json, \.yaml, "
                                                r"\.yml, \.toml") as info:
        load_track(tmp_path / name)
    assert info.value.path == str(tmp_path / name)


def test_suffix_case_insensitive(tmp_path: Path) -> None:
    shutil.copy(DATA / "lsy-2025.json", tmp_path / "T.JSON")
    assert load_track(tmp_path / "T.JSON").name == "lsy-2025"


def test_missing_file_directory_and_non_text(tmp_path: Path) -> None:
    with pytest.raises(InvalidTrackError, match="no such file") as info:
        load_track(tmp_path / "nope.json")
    assert info.value.path == str(tmp_path / "nope.json")
    (tmp_path / "dir.json").mkdir()
    with pytest.raises(InvalidTrackError, match="directory"):
        load_track(tmp_path / "dir.json")
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00{")
    with pytest.raises(InvalidTrackError, match="not UTF-8"):
        load_track(tmp_path / "bin.json")


def test_file_over_20_mb_refused(tmp_path: Path) -> None:
    big = tmp_path / "big.json"
    with big.open("wb") as fh:
        fh.truncate(MAX_FILE_BYTES + 1)  # sparse: no 20 MB actually written
    with pytest.raises(InvalidTrackError, match="limit") as info:
        load_track(big)
    assert info.value.path == str(big)


def test_document_errors_keep_field_path_and_note_the_file(tmp_path: Path) -> None:
    doc = json.loads((DATA / "five-gate-loop.json").read_text())
    doc["gates"][3]["position"][1] = "x"
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(InvalidTrackError) as info:
        load_track(tmp_path / "bad.json")
    assert info.value.path == "gates[3].position[1]"
    assert any("bad.json" in note for note in info.value.__notes__)


def test_save_and_load_track(tmp_path: Path) -> None:
    track = load_track(DATA / "challenge_hard.yaml")
    out = tmp_path / "fg.json"
    save_track(out, track)
    text = out.read_text()
    assert text.endswith("\n") and json.loads(text)["format"] == "trackdesigner/track@1"
    jsonschema.validate(json.loads(text), track_schema())
    back = load_track(out)
    assert back.name == track.name and len(back.gates) == 4
    for a, b in zip(back.gates, track.gates, strict=True):
        np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-12)
    with pytest.raises(InvalidOptionError, match=r"\.yaml"):
        save_track(tmp_path / "fg.yaml", track)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fg.json"]


@pytest.mark.parametrize("suffix", [".json", ".csv"])
def test_save_and_load_trajectory(tmp_path: Path, suffix: str) -> None:
    traj = trajectory()
    path = tmp_path / f"t{suffix}"
    save_trajectory(path, traj)
    back = load_trajectory(path, gate_times=traj.gate_times_s)
    np.testing.assert_array_equal(back.coefficients, traj.coefficients)
    np.testing.assert_array_equal(back.gate_times_s, traj.gate_times_s)
    assert path.read_text().startswith("Duration,x^0" if suffix == ".csv" else "{")


def test_save_trajectory_refusals_leave_nothing(tmp_path: Path) -> None:
    with pytest.raises(InvalidOptionError, match=r"'\.txt'.*\.json, \.csv"):
        save_trajectory(tmp_path / "t.txt", trajectory())
    with pytest.raises(InvalidOptionError, match="degree 9"):
        save_trajectory(tmp_path / "t.csv", trajectory(degree=9))
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(InvalidTrajectoryError, match="unsupported suffix"):
        load_trajectory(tmp_path / "t.yaml")
    with pytest.raises(InvalidTrajectoryError, match="no such file"):
        load_trajectory(tmp_path / "t.json")


def test_atomic_write_replaces_and_keeps_mode(tmp_path: Path) -> None:
    target = tmp_path / "a.json"
    atomic_write_text(target, "one")
    assert target.read_text() == "one"
    assert stat.S_IMODE(target.stat().st_mode) == files.NEW_FILE_MODE
    os.chmod(target, 0o600)
    atomic_write_text(target, "twö\n")
    assert target.read_bytes() == "twö\n".encode()
    assert stat.S_IMODE(target.stat().st_mode) == 0o600
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("failing", ["replace", "fsync"])
@pytest.mark.parametrize("exc", [OSError("disk full"), KeyboardInterrupt()])
def test_atomic_write_failure_leaves_old_file_and_no_temp(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, failing: str,
        exc: BaseException) -> None:
    target = tmp_path / "track.json"
    target.write_text("old contents")

    def boom(*args: object, **kwargs: object) -> None:
        raise exc

    monkeypatch.setattr(files.os, failing, boom)
    with pytest.raises(type(exc)):
        atomic_write_text(target, "new contents")
    monkeypatch.undo()
    assert target.read_text() == "old contents"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["track.json"]


def test_atomic_write_into_missing_directory_fails_cleanly(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        atomic_write_text(tmp_path / "missing" / "x.json", "x")
    assert list(tmp_path.iterdir()) == []


def test_schema_is_package_data_and_valid() -> None:
    schema = track_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["$schema"].endswith("2020-12/schema")
