"""The package-level API: ``trackdesigner.plan_trajectory`` plans as ``trackdesigner solve``
does by default and takes a file's path, ``simulate`` documents itself, ``dir()`` shows only
the public names."""

from __future__ import annotations

import inspect
import json
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import trackdesigner
from trackdesigner.app.summary import plan_summary
from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.planning import pipeline

DATA = Path(__file__).resolve().parent / "data"
ROOT = Path(__file__).resolve().parents[1]


def _solve_json(*args: str) -> dict[str, object]:
    out = subprocess.run([sys.executable, "-m", "trackdesigner", "solve", "--json", *args],
                         capture_output=True, text=True, check=False, cwd=ROOT, timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_the_default_plan_is_trackdesigner_solves() -> None:
    cli = _solve_json()
    track = trackdesigner.default_track()
    plan = trackdesigner.plan_trajectory(track)
    ours = plan_summary(track, plan, 0.0)
    assert ours["lap_time_s"] == pytest.approx(cli["lap_time_s"], rel=1e-9)
    assert ours["flight_time_s"] == pytest.approx(cli["flight_time_s"], rel=1e-9)
    assert ours["feasible"] is cli["feasible"] is True
    assert plan.limits_timing is not None  # within the limits, not a constant speed
    # the core planner alone still defaults to the paper's constant 8 m/s: a slower lap
    core = pipeline.plan_trajectory(track)
    assert core.feasibility is None
    assert plan_summary(track, core, 0.0)["lap_time_s"] > 1.2 * ours["lap_time_s"]


def test_a_given_timing_and_vehicle_are_kept() -> None:
    track = trackdesigner.default_track()
    fixed = trackdesigner.plan_trajectory(track, timing=trackdesigner.TimingSpec(speed_mps=9.0))
    assert fixed.limits_timing is None and fixed.feasibility is not None
    cli = _solve_json("--speed", "9")
    assert plan_summary(track, fixed, 0.0)["lap_time_s"] == pytest.approx(cli["lap_time_s"],
                                                                          rel=1e-9)


@pytest.mark.parametrize("as_path", [str, Path])
def test_a_track_file_path_is_read(as_path: type) -> None:
    path = DATA / "five-gate-loop.json"
    from_path = trackdesigner.plan_trajectory(as_path(path))
    from_track = trackdesigner.plan_trajectory(trackdesigner.load_track(path))
    assert from_path.trajectory.duration_s == pytest.approx(from_track.trajectory.duration_s,
                                                            rel=1e-12)
    assert from_path.trajectory.n_segments == from_track.trajectory.n_segments


def test_a_missing_file_or_a_wrong_type_is_named(tmp_path: Path) -> None:
    missing = tmp_path / "nope.json"
    with pytest.raises(InvalidTrackError, match=r"nope\.json"):
        trackdesigner.plan_trajectory(missing)
    with pytest.raises(TypeError, match=r"track must be a Track or the path.*got int"):
        trackdesigner.plan_trajectory(42)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"vehicle must be a Vehicle.*got float"):
        trackdesigner.plan_trajectory(trackdesigner.default_track(), vehicle=1.0)  # type: ignore[arg-type]
    # the core planner names the argument and what to pass instead of an AttributeError
    with pytest.raises(TypeError, match=r"track must be a Track, got str.*load_track"):
        pipeline.plan_trajectory("file.json")  # type: ignore[arg-type]


def test_dir_lists_only_the_public_api() -> None:
    names = dir(trackdesigner)
    assert names == sorted(trackdesigner.__all__)
    assert set(trackdesigner.__all__) == set(trackdesigner._EXPORTS) | {"__version__"}
    for helper in ("Any", "TYPE_CHECKING", "annotations", "importlib", "_numba_cache"):
        assert helper not in names
    assert not hasattr(trackdesigner, "Any") and not hasattr(trackdesigner, "importlib")
    for name in trackdesigner.__all__:
        assert getattr(trackdesigner, name) is not None


def test_simulate_is_documented() -> None:
    doc = inspect.getdoc(trackdesigner.simulate) or ""
    for section in ("Args:", "Returns:", "Raises:", "Example::"):
        assert section in doc
    args = doc.split("Args:")[1].split("Returns:")[0]
    for name in inspect.signature(trackdesigner.simulate).parameters:
        assert re.search(rf"^\s+{name}:", args, re.MULTILINE), f"{name} is not documented"
    for unit in ("m/s", "rad/s", "wxyz", "world", "(M, 17)"):
        assert unit in doc


def _run(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=False, cwd=ROOT, timeout=900)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_simulates_example_runs() -> None:
    """simulate's example: a full lap of the built-in track with the LQR."""
    example = (inspect.getdoc(trackdesigner.simulate) or "").split("Example::")[1]
    outcome, gates, rmse = _run(textwrap.dedent(example)).split()
    assert (outcome, gates) == ("finished", "15") and float(rmse) < 0.1


def test_the_readmes_python_example_runs() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", readme, re.DOTALL)
    assert len(blocks) == 1 and "plan_trajectory(track)" in blocks[0]
    outcome, laps = _run(blocks[0]).split(maxsplit=1)
    assert outcome == "finished" and len(json.loads(laps)) == 1
