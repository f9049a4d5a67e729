"""Simulations in the worker pool: the REST contract, validation, the bounded queue, eviction,
failures as failed jobs, and shutdown."""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from trackdesigner import cli
from trackdesigner.server.api.app import create_app
from trackdesigner.server.api.errors import Busy, NotFound
from trackdesigner.server.api.jobs import FlightLog, JobContext, JobOutput, SimulationJobs
from trackdesigner.server.api.settings import Settings

# A short open course (flown at 4 m/s in about 6 s of simulated time, well under 1 s of CPU).
SHORT_TRACK: dict[str, Any] = {
    "name": "short", "start": {"position": [0.0, 0.0, 1.0], "yaw_deg": 0.0},
    "gates": [{"name": "A", "position": [6.0, 0.0, 1.5], "yaw_deg": 0.0},
              {"name": "B", "position": [12.0, 2.0, 1.5], "yaw_deg": 0.0},
              {"name": "C", "position": [18.0, 0.0, 1.5], "yaw_deg": 0.0}]}
# Two gates in one place: the planner refuses it (a single gate plans, from its start rule).
UNPLANNABLE: dict[str, Any] = {"name": "twins", "gates": [{"position": [0.0, 0.0, 1.0]},
                                                         {"position": [0.0, 0.0, 1.0]}]}
UNPLANNABLE_REASON = "coincide"
HEX32 = re.compile(r"^[0-9a-f]{32}$")
TIMING_KEYS = {"wall_time_s", "realtime_factor", "controller_solve_ms_p50",
               "controller_solve_ms_p99", "startup_s", "compile_s"}


def post_track(client: TestClient, doc: dict[str, Any]) -> str:
    r = client.post("/tracks", json=doc)
    assert r.status_code == 201, r.text
    return str(r.json()["id"])


def wait_finished(client: TestClient, sim_id: str, timeout_s: float = 60.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        body = client.get(f"/simulations/{sim_id}").json()
        if body["status"] in ("done", "failed"):
            return body
        assert time.monotonic() < deadline, f"simulation still {body['status']}"
        time.sleep(0.02)


def leaked_threads(before: set[threading.Thread], grace_s: float = 3.0) -> list[str]:
    """Threads started since ``before`` still alive. Ours (trackdesigner-*) must be gone at
    once; others (AnyIO's idle thread-pool workers of a closed event loop) get ``grace_s``."""
    ours = [t.name for t in set(threading.enumerate()) - before
            if t.is_alive() and t.name.startswith("trackdesigner")]
    if ours:
        return ours
    deadline = time.monotonic() + grace_s
    while True:
        alive = [t.name for t in set(threading.enumerate()) - before if t.is_alive()]
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.05)


def blocking_task(release: threading.Event, started: threading.Event | None = None) -> Any:
    def task(ctx: JobContext) -> JobOutput:
        if started is not None:
            started.set()
        while not release.wait(0.01):
            if ctx.stop.is_set():
                from trackdesigner.server.api.jobs import Cancelled

                raise Cancelled("cancelled: the server shut down")
        return JobOutput({"ok": True}, None)

    return task


@pytest.fixture
def tight_client(tmp_path: Path) -> Iterator[TestClient]:
    """One worker, at most one waiting simulation."""
    settings = Settings(data_dir=tmp_path / "tight", live=False, simulation_workers=1,
                        simulation_queue=1)
    with TestClient(create_app(settings)) as c:
        yield c


def test_simulation_matches_the_cli(client: TestClient, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    tid = post_track(client, SHORT_TRACK)
    r = client.post(f"/tracks/{tid}/simulations", json={"speed": 4})
    assert r.status_code == 202, r.text
    sim_id = r.json()["id"]
    assert HEX32.match(sim_id) and r.headers["location"] == f"/simulations/{sim_id}"
    body = wait_finished(client, sim_id)
    assert body["status"] == "done" and body["error"] is None and body["progress"] == 1.0
    metrics = body["metrics"]
    assert metrics["controller"] == "mpc" and metrics["completed"] is True
    assert metrics["gates_passed"] == metrics["gates_total"] == 3
    assert metrics["warnings"] == []  # the track's, as simulate --json's

    track_file = tmp_path / "short.json"
    track_file.write_text(json.dumps(SHORT_TRACK))
    out = tmp_path / "cli"
    assert cli.main(["simulate", str(track_file), "--speed", "4", "--controller", "mpc", "--json",
                     "--out", str(out)]) == 0
    expected = json.loads(capsys.readouterr().out)
    expected.pop("out")
    assert set(metrics) == set(expected)
    # the warm-up before the flight's clock: the wall time and real-time factor are the flight's
    assert metrics["startup_s"] >= metrics["compile_s"] >= 0.0
    assert metrics["realtime_factor"] == pytest.approx(metrics["sim_time_s"]
                                                       / metrics["wall_time_s"], rel=1e-6)
    for key in set(expected) - TIMING_KEYS:
        assert metrics[key] == expected[key], key

    log = client.get(f"/simulations/{sim_id}/log.csv")
    assert log.status_code == 200 and log.headers["content-type"].startswith("text/csv")
    assert "attachment" in log.headers["content-disposition"]
    assert log.text == (out / "flight.csv").read_text()


def test_lqr_with_gusty_wind_and_options(client: TestClient) -> None:
    tid = post_track(client, SHORT_TRACK)
    req = {"controller": "lqr", "speed": 4.0, "vehicle": "racer", "seed": 7,
           "drag_compensation": False,
           "wind": {"mean": [0.5, 0.0, 0.0], "gust_std": 0.3, "tau": 1.5}}
    r = client.post(f"/tracks/{tid}/simulations", json=req)
    assert r.status_code == 202, r.text
    body = wait_finished(client, r.json()["id"])
    assert body["status"] == "done", body
    assert body["metrics"]["controller"] == "lqr"
    r2 = client.post(f"/tracks/{tid}/simulations", json={**req, "wind": [0.5, 0.0, 0.0]})
    assert wait_finished(client, r2.json()["id"])["status"] == "done"


def test_planner_failure_fails_the_job_with_the_reason(client: TestClient) -> None:
    tid = post_track(client, UNPLANNABLE)
    r = client.post(f"/tracks/{tid}/simulations", json={})
    assert r.status_code == 202
    body = wait_finished(client, r.json()["id"])
    assert body["status"] == "failed" and body["metrics"] is None
    assert UNPLANNABLE_REASON in body["error"]
    log = client.get(f"/simulations/{r.json()['id']}/log.csv")
    assert log.status_code == 409 and "failed" in log.json()["detail"][0]["msg"]


def test_too_long_a_flight_fails_the_job(client: TestClient) -> None:
    tid = post_track(client, SHORT_TRACK)
    r = client.post(f"/tracks/{tid}/simulations", json={"speed": 0.05})
    body = wait_finished(client, r.json()["id"])
    assert body["status"] == "failed" and "at most 300 s" in body["error"]


def test_log_while_not_done_is_409(client: TestClient) -> None:
    release, started = threading.Event(), threading.Event()
    jobs = client.app.state.jobs  # type: ignore[attr-defined]
    busy = jobs.submit(blocking_task(release, started))
    queued = jobs.submit(blocking_task(release))
    try:
        assert started.wait(5)
        assert client.get(f"/simulations/{busy}").json()["status"] == "running"
        assert client.get(f"/simulations/{queued}").json()["status"] == "queued"
        for sim_id, status in ((busy, "running"), (queued, "queued")):
            r = client.get(f"/simulations/{sim_id}/log.csv")
            assert r.status_code == 409
            assert status in r.json()["detail"][0]["msg"]
    finally:
        release.set()
    assert wait_finished(client, queued)["status"] == "done"


def test_unknown_and_malformed_ids_are_404(client: TestClient) -> None:
    for path in ("/simulations/nope", "/simulations/" + "0" * 32, "/simulations/" + "A" * 32,
                 "/simulations/" + "0" * 33, "/simulations/nope/log.csv",
                 "/simulations/" + "0" * 32 + "/log.csv"):
        r = client.get(path)
        assert r.status_code == 404, path
        assert "no simulation" in r.json()["detail"][0]["msg"]
    r = client.post("/tracks/" + "0" * 32 + "/simulations", json={})
    assert r.status_code == 404 and "no track" in r.json()["detail"][0]["msg"]
    assert client.post("/tracks/not-an-id/simulations", json={}).status_code == 404


@pytest.mark.parametrize(("body", "loc"), [
    ({"speed": True}, "speed"), ({"speed": "8"}, "speed"), ({"speed": 0}, "speed"),
    ({"speed": -1}, "speed"), ({"speed": 50.5}, "speed"),
    ({"controller": "pid"}, "controller"), ({"controller": 1}, "controller"),
    ({"vehicle": "../etc/passwd"}, "vehicle"), ({"vehicle": ""}, "vehicle"),
    ({"seed": -1}, "seed"), ({"seed": 2**32}, "seed"), ({"seed": 1.5}, "seed"),
    ({"seed": True}, "seed"), ({"seed": "1"}, "seed"),
    ({"drag_compensation": 1}, "drag_compensation"),
    ({"drag_compensation": "yes"}, "drag_compensation"),
    ({"wind": [1, 2]}, "wind"), ({"wind": [1, 2, 3, 4]}, "wind"), ({"wind": [1, "a", 3]}, "wind"),
    ({"wind": [True, 0, 0]}, "wind"), ({"wind": [60, 0, 0]}, "wind"), ({"wind": "east"}, "wind"),
    ({"wind": 3}, "wind"), ({"wind": {"mean": [1, 2]}}, "wind"),
    ({"wind": {"mean": [0, 0, 0], "gust_std": -1}}, "wind"),
    ({"wind": {"mean": [0, 0, 0], "tau": 0}}, "wind"),
    ({"wind": {"mean": [40, 40, 0]}}, "wind"), ({"wind": {"speed": 3}}, "wind"),
    ({"colour": "red"}, "colour"),
])
def test_strict_request_validation(client: TestClient, body: dict[str, Any], loc: str) -> None:
    tid = post_track(client, SHORT_TRACK)
    r = client.post(f"/tracks/{tid}/simulations", json=body)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert any(d["loc"].startswith(loc) for d in detail), detail
    assert client.app.state.jobs.list() == []  # type: ignore[attr-defined]


def test_nan_and_non_object_bodies_are_422(client: TestClient) -> None:
    tid = post_track(client, SHORT_TRACK)
    for raw in ('{"speed": NaN}', '{"speed": 1e400}', '{"wind": [Infinity, 0, 0]}', "[]",
                "not json"):
        r = client.post(f"/tracks/{tid}/simulations", content=raw,
                        headers={"content-type": "application/json"})
        assert r.status_code == 422, raw


def test_queue_is_bounded_and_submitting_never_blocks(tight_client: TestClient) -> None:
    client = tight_client
    tid = post_track(client, SHORT_TRACK)
    release, started = threading.Event(), threading.Event()
    jobs = client.app.state.jobs  # type: ignore[attr-defined]
    jobs.submit(blocking_task(release, started))  # occupies the only worker
    try:
        assert started.wait(5)
        t0 = time.perf_counter()
        first = client.post(f"/tracks/{tid}/simulations", json={"speed": 4})
        assert first.status_code == 202
        second = client.post(f"/tracks/{tid}/simulations", json={"speed": 4})
        assert time.perf_counter() - t0 < 1.0
        assert second.status_code == 429
        assert "waiting" in second.json()["detail"][0]["msg"]
        assert client.get(f"/simulations/{first.json()['id']}").json()["status"] == "queued"
    finally:
        release.set()
    assert wait_finished(client, first.json()["id"])["status"] == "done"
    again = client.post(f"/tracks/{tid}/simulations", json={"speed": 4})
    assert again.status_code == 202


def test_pool_keeps_the_last_finished_jobs_and_bounds_the_logs() -> None:
    log = FlightLog(("t_s", "x_m"), np.zeros((1000, 2)))  # 16000 bytes

    def quick(ctx: JobContext) -> JobOutput:
        return JobOutput({"ok": True}, log)

    jobs = SimulationJobs(1, 10, keep=3, log_budget_bytes=2 * log.nbytes)
    try:
        ids = [jobs.submit(quick) for _ in range(5)]
        deadline = time.monotonic() + 10
        while jobs.counts()["done"] < 3 or jobs.counts()["queued"] or jobs.counts()["running"]:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        for old in ids[:2]:
            with pytest.raises(NotFound):
                jobs.get(old)
        views = [jobs.get(i) for i in ids[2:]]
        assert [v.status for v in views] == ["done"] * 3
        assert [v.log is not None for v in views] == [False, True, True]
        assert views[0].log_evicted
        assert [v.id for v in jobs.list()] == ids[:1:-1]
    finally:
        jobs.shutdown()


def test_evicted_log_is_404_with_a_reason(client: TestClient) -> None:
    client.app.state.jobs.log_budget_bytes = 0  # type: ignore[attr-defined]
    tid = post_track(client, SHORT_TRACK)
    sim_id = client.post(f"/tracks/{tid}/simulations", json={"speed": 4}).json()["id"]
    body = wait_finished(client, sim_id)
    assert body["status"] == "done" and body["log_available"] is False
    r = client.get(f"/simulations/{sim_id}/log.csv")
    assert r.status_code == 404 and "no longer kept" in r.json()["detail"][0]["msg"]


def test_pool_queue_limit_and_shutdown_cancel() -> None:
    jobs = SimulationJobs(1, 1)
    release, started = threading.Event(), threading.Event()
    running = jobs.submit(blocking_task(release, started))
    assert started.wait(5)
    waiting = jobs.submit(blocking_task(release))
    with pytest.raises(Busy):
        jobs.submit(blocking_task(release))
    t0 = time.perf_counter()
    jobs.shutdown()
    assert time.perf_counter() - t0 < 2.0
    assert not any(t.name.startswith("trackdesigner-sim") for t in threading.enumerate())
    for sim_id in (running, waiting):
        view = jobs.get(sim_id)
        assert view.status == "failed" and "cancelled" in (view.error or "")
    with pytest.raises(Busy):
        jobs.submit(blocking_task(release))


def test_a_simulation_task_reports_progress_and_stops_when_told() -> None:
    from trackdesigner.app.flight import FlightSpec
    from trackdesigner.io.formats.track_json import track_from_dict
    from trackdesigner.server.api.jobs import Cancelled, simulation_task

    task = simulation_task(track_from_dict(SHORT_TRACK), FlightSpec(speed_mps=4.0))
    seen: list[float] = []
    out = task(JobContext(threading.Event(), seen.append))
    assert out.metrics["completed"] is True and out.log is not None
    assert seen == sorted(seen) and 0.0 < seen[0] and seen[-1] <= 1.0

    stop, calls = threading.Event(), []

    def progress(fraction: float) -> None:  # stop at 10 %: the task ends at the next step
        calls.append(fraction)
        if fraction >= 0.1:
            stop.set()

    with pytest.raises(Cancelled, match="shut down"):
        task(JobContext(stop, progress))
    assert calls[-1] < 0.15


def test_a_crashing_task_fails_its_job_not_the_server() -> None:
    def broken(ctx: JobContext) -> JobOutput:
        raise ZeroDivisionError("boom")

    jobs = SimulationJobs(1, 1)
    try:
        sim_id = jobs.submit(broken)
        deadline = time.monotonic() + 5
        while jobs.get(sim_id).status != "failed":
            assert time.monotonic() < deadline
            time.sleep(0.01)
        assert "boom" in (jobs.get(sim_id).error or "")
    finally:
        jobs.shutdown()


def test_list_and_no_leaked_threads(settings: Settings) -> None:
    before = set(threading.enumerate())
    with TestClient(create_app(settings)) as client:
        tid = post_track(client, SHORT_TRACK)
        ids = [client.post(f"/tracks/{tid}/simulations", json={"speed": 4}).json()["id"]
               for _ in range(2)]
        listed = client.get("/simulations").json()
        assert [s["id"] for s in listed] == ids[::-1]
        # leave the second one queued or running: shutdown must still end promptly
    assert leaked_threads(before) == []
