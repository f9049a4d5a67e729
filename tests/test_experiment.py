"""``trackdesigner experiment`` writes its whole report on a short track."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from trackdesigner.cli import main

DATA = Path(__file__).resolve().parent / "data"
FILES = {"report.md", "report.html", "metrics.json", "trajectory.json",
         "horizon_sharpest_turn.png", "errors_lqr_drag.png", "errors_mpc_drag.png",
         "errors_lqr_nodrag.png", "errors_mpc_nodrag.png"}


def test_experiment_writes_every_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "exp"
    code = main(["experiment", str(DATA / "five-gate-loop.json"), "--speed", "4",
                 "--out", str(out), "--json"])
    assert {p.name for p in out.iterdir()} == FILES
    doc = json.loads((out / "metrics.json").read_text())
    # Exit 3 exactly when a flight crashed or fell short of its gates (no --duration: every
    # gate was due before the flight ended).
    failed = any(r["crashed"] or r["gates_passed"] < r["gates_total"]
                 for r in doc["runs"].values())
    assert code == (3 if failed else 0)
    assert set(doc["runs"]) == {"lqr_drag", "mpc_drag", "lqr_nodrag", "mpc_nodrag"}
    for key, run in doc["runs"].items():
        assert run["controller"] == key.split("_")[0]
        for axis in ("x", "y", "z", "vx", "vy", "vz"):
            assert run[f"rmse_{axis}"] >= 0 and run[f"max_{axis}"] >= run[f"rmse_{axis}"]
        assert run["controller_solve_ms_p99"] >= run["controller_solve_ms_p50"] > 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["findings"] == doc["findings"]
    md, page = (out / "report.md").read_text(), (out / "report.html").read_text()
    for run in doc["runs"].values():  # the same content in both
        assert run["label"] in md and run["label"] in page
        assert f"{run['rmse_position_m']:.3f}" in md and f"{run['rmse_position_m']:.3f}" in page
    for name in FILES - {"report.md", "report.html", "metrics.json", "trajectory.json"}:
        assert name in md and name in page
        assert (out / name).read_bytes()[:4] == b"\x89PNG"


def test_experiment_needs_an_output_directory(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["experiment", "--speed", "4"])
    assert info.value.code == 2
