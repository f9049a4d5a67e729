"""Sweeps over REST: ``POST /tracks/{id}/sweeps`` (202), ``GET /sweeps/{id}`` with progress
and, when done, the records ``run_sweep`` gives for the same spec; validation (422), unknown
ids (404), the bounded queue (429) and shutdown. The app is the real one with the sweep
router and pool added (as ``app.py`` will wire them)."""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from trackdesigner.app.sweep import run_sweep
from trackdesigner.server.api.app import create_app
from trackdesigner.server.api.errors import Busy, NotFound
from trackdesigner.server.api.jobs import Cancelled
from trackdesigner.server.api.settings import Settings
from trackdesigner.server.api.sweep_jobs import SweepContext, SweepJobs, SweepOutput, sweep_task
from trackdesigner.server.api.sweep_schemas import SweepRequest

SHORT_TRACK: dict[str, Any] = {
    "name": "short", "start": {"position": [0.0, 0.0, 1.0], "yaw_deg": 0.0},
    "gates": [{"name": "A", "position": [6.0, 0.0, 1.5], "yaw_deg": 0.0},
              {"name": "B", "position": [12.0, 2.0, 1.5], "yaw_deg": 0.0},
              {"name": "C", "position": [18.0, 0.0, 1.5], "yaw_deg": 0.0}]}
SWEEP: dict[str, Any] = {"runs": 3, "seed": 5, "controller": "mpc",
                         "wind": {"mean": [2.0, 0.0, 0.0], "gust_std": 1.0},
                         "perturb_gates": {"xy_m": 0.15, "z_m": 0.1, "yaw_deg": 11.5},
                         "perturb_mass_pct": 10.0, "noise": {"position": 0.02}}
HEX32 = re.compile(r"^[0-9a-f]{32}$")


def make_client(tmp_path: Path, pool: SweepJobs) -> Iterator[TestClient]:
    app = create_app(Settings(data_dir=tmp_path / "data", live=False))
    try:
        with TestClient(app) as c:
            app.state.sweeps.shutdown()  # the app's own pool, replaced by the test's
            app.state.sweeps = pool
            yield c
    finally:
        pool.shutdown()


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    yield from make_client(tmp_path, SweepJobs(1, 2, sweep_workers=1))


def post_track(client: TestClient) -> str:
    r = client.post("/tracks", json=SHORT_TRACK)
    assert r.status_code == 201, r.text
    return str(r.json()["id"])


def wait_finished(client: TestClient, sweep_id: str, timeout_s: float = 60.0
                  ) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        body = client.get(f"/sweeps/{sweep_id}").json()
        if body["status"] in ("done", "failed"):
            return body
        assert time.monotonic() < deadline, f"sweep still {body['status']}"
        time.sleep(0.05)


def without_wall_time(runs: Any) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in runs]


def test_a_sweep_runs_in_the_background_and_reports_every_run(client: TestClient) -> None:
    track_id = post_track(client)
    r = client.post(f"/tracks/{track_id}/sweeps", json=SWEEP)
    assert r.status_code == 202, r.text
    body = r.json()
    assert HEX32.match(body["id"]) and body["status"] == "queued"
    assert r.headers["Location"] == f"/sweeps/{body['id']}"
    done = wait_finished(client, body["id"])
    assert done["status"] == "done", done["error"]
    assert done["progress"] == {"done": 3, "total": 3} and done["error"] is None
    assert done["summary"]["runs"] == 3 and 0.0 <= done["summary"]["success_rate"] <= 1.0
    assert [run["index"] for run in done["runs"]] == [0, 1, 2]
    # the records run_sweep gives for the same request
    track = client.app.state.store.get(track_id)  # type: ignore[attr-defined]
    spec = SweepRequest.model_validate(SWEEP).to_sweep_spec(track)
    assert spec.perturbation.gate_yaw_deg == 11.5 and spec.flight.noise.position_std_m == 0.02
    assert without_wall_time(done["runs"]) == without_wall_time(run_sweep(spec, workers=1).runs)
    listed = client.get("/sweeps").json()
    assert listed[0]["id"] == body["id"] and listed[0]["progress"]["done"] == 3


def test_unknown_tracks_and_sweeps_are_404(client: TestClient) -> None:
    r = client.post("/tracks/nope/sweeps", json=SWEEP)
    assert r.status_code == 404
    for ident in ("0" * 32, "not-an-id"):
        r = client.get(f"/sweeps/{ident}")
        assert r.status_code == 404
        detail = r.json()["detail"][0]
        assert detail["loc"] == "id" and detail["type"] == "not_found"
        assert "no sweep" in detail["msg"]


@pytest.mark.parametrize(("change", "loc"), [
    ({"runs": 0}, "runs"), ({"runs": 1001}, "runs"), ({"runs": "3"}, "runs"),
    ({"perturb_gates": {"xy_m": -0.1}}, "perturb_gates.xy_m"),
    ({"perturb_gates": {"xy_m": 0.1, "spin": 1}}, "perturb_gates.spin"),
    ({"perturb_mass_pct": 90.0}, "perturb_mass_pct"),
    ({"noise": {"position": -1.0}}, "noise.position"),
    ({"controller": "pid"}, "controller"), ({"workers": 4}, "workers"),
])
def test_bad_requests_are_422_naming_the_field(client: TestClient, change: dict[str, Any],
                                                loc: str) -> None:
    track_id = post_track(client)
    r = client.post(f"/tracks/{track_id}/sweeps", json={**SWEEP, **change})
    assert r.status_code == 422, r.text
    assert loc in [d["loc"] for d in r.json()["detail"]]
    assert client.get("/sweeps").json() == []  # nothing queued


def blocking(release: threading.Event, started: threading.Event | None = None) -> Any:
    def task(ctx: SweepContext) -> SweepOutput:
        if started is not None:
            started.set()
        while not release.wait(0.01):
            if ctx.stop.is_set():
                raise Cancelled("cancelled: the server shut down")
        return SweepOutput({"runs": 0}, [])

    return task


def test_a_full_queue_is_429(tmp_path: Path) -> None:
    pool = SweepJobs(1, 1, sweep_workers=1)
    release, started = threading.Event(), threading.Event()
    try:
        for c in make_client(tmp_path, pool):
            track_id = post_track(c)
            running = pool.submit(blocking(release, started), 1)
            assert started.wait(10)
            waiting = pool.submit(blocking(release), 1)
            r = c.post(f"/tracks/{track_id}/sweeps", json=SWEEP)
            assert r.status_code == 429
            assert r.json()["detail"][0]["type"] == "busy"
            assert "sweeps are waiting" in r.json()["detail"][0]["msg"]
            assert c.get(f"/sweeps/{running}").json()["status"] == "running"
            assert c.get(f"/sweeps/{waiting}").json()["status"] == "queued"
            release.set()
    finally:
        release.set()


def test_shutdown_cancels_the_waiting_and_the_running_sweeps() -> None:
    pool = SweepJobs(1, 2)
    started, never = threading.Event(), threading.Event()
    running = pool.submit(blocking(never, started), 5)
    waiting = pool.submit(blocking(never), 5)
    assert started.wait(10)
    pool.shutdown(timeout_s=5)
    for ident in (running, waiting):
        view = pool.get(ident)
        assert view.status == "failed" and "cancelled" in (view.error or "")
    with pytest.raises(Busy):
        pool.submit(blocking(never), 1)
    with pytest.raises(NotFound):
        pool.get("f" * 32)


def test_a_sweep_task_stops_between_runs_when_the_server_stops(tmp_path: Path) -> None:
    from trackdesigner.app.flight import FlightSpec
    from trackdesigner.app.sweep import SweepSpec
    from trackdesigner.core.track.model import Gate, StartPose, Track

    track = Track("short", (Gate((6.0, 0.0, 1.5)), Gate((12.0, 2.0, 1.5))),
                  start=StartPose((0.0, 0.0, 1.0)))
    stop, seen = threading.Event(), []

    def progress(done: int, total: int) -> None:
        seen.append((done, total))
        stop.set()  # the server shuts down during the first run

    with pytest.raises(Cancelled):
        sweep_task(SweepSpec(track, FlightSpec(), runs=5))(SweepContext(stop, progress))
    assert seen == [(1, 5)]
