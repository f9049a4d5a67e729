"""The live flight: GET/PUT /live, the /live/stream messages, real time with 10 subscribers
on a real server, restarts, and a prompt shutdown without leaked threads."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import uvicorn
from fastapi.testclient import TestClient
from websockets.asyncio.client import connect

from trackdesigner.app.flight import FlightSpec
from trackdesigner.server.api.app import create_app
from trackdesigner.server.api.live import LiveSession
from trackdesigner.server.api.settings import Settings

from .test_simulations import (
    SHORT_TRACK,
    UNPLANNABLE,
    UNPLANNABLE_REASON,
    leaked_threads,
    post_track,
)

TINY_TRACK: dict[str, Any] = {  # finishes after about 2 s at 4 m/s
    "name": "tiny", "start": {"position": [0.0, 0.0, 1.0], "yaw_deg": 0.0},
    "gates": [{"name": "A", "position": [4.0, 0.0, 1.2], "yaw_deg": 0.0}]}
STREAM_KEYS = {"t", "position", "velocity", "attitude_wxyz", "reference_position", "predicted",
               "reference_horizon", "gates_passed", "lap", "crashed", "crash_reason",
               "crash_detail"}
LIVE_KEYS = {"track_id", "track_name", "controller", "speed", "running", "state"}


def live_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "trackdesigner-live" and t.is_alive()]


def is_vector(v: Any, n: int) -> bool:
    return isinstance(v, list) and len(v) == n and all(isinstance(x, float) for x in v)


def test_get_live_without_the_thread(client: TestClient) -> None:
    body = client.get("/live").json()
    assert LIVE_KEYS <= set(body)
    assert body["track_id"] is None and body["track_name"] == "Lakeside 15"
    assert body["controller"] == "mpc" and body["speed"] == 8.0 and body["running"] is False
    state = body["state"]
    assert STREAM_KEYS <= set(state) and state["t"] == 0.0 and state["gates_passed"] == 0
    assert is_vector(state["position"], 3) and is_vector(state["attitude_wxyz"], 4)
    assert live_threads() == []


def test_put_live_switches_track_and_controller(client: TestClient) -> None:
    tid = post_track(client, SHORT_TRACK)
    r = client.put("/live", json={"track_id": tid, "controller": "lqr", "speed": 4})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["track_id"] == tid and body["track_name"] == "short"
    assert body["controller"] == "lqr" and body["speed"] == 4.0
    assert body["state"]["t"] == 0.0 and body["state"]["track_id"] == tid
    assert body["state"]["position"] == [0.0, 0.0, 1.0]
    assert client.get("/live").json() == body
    back = client.put("/live", json={"track_id": None}).json()
    assert back["track_id"] is None and back["track_name"] == "Lakeside 15"
    assert back["controller"] == "mpc" and back["flight"] > body["flight"]


def test_put_live_unknown_track_and_planner_failure_keep_the_flight(client: TestClient) -> None:
    tid = post_track(client, SHORT_TRACK)
    before = client.put("/live", json={"track_id": tid, "speed": 4}).json()
    r = client.put("/live", json={"track_id": "0" * 32})
    assert r.status_code == 404 and "no track" in r.json()["detail"][0]["msg"]
    bad = post_track(client, UNPLANNABLE)
    r = client.put("/live", json={"track_id": bad})
    assert r.status_code == 422 and UNPLANNABLE_REASON in r.json()["detail"][0]["msg"]
    assert client.get("/live").json() == before


@pytest.mark.parametrize("body", [{"track_id": 5}, {"track_id": ""}, {"speed": "fast"},
                                  {"speed": 0}, {"controller": "pid"}, {"seed": -1},
                                  {"wind": [1, 2]}, {"laps": 3}])
def test_put_live_validation(client: TestClient, body: dict[str, Any]) -> None:
    r = client.put("/live", json=body)
    assert r.status_code == 422, r.text


def test_stream_messages(live_client: TestClient) -> None:
    msgs: list[dict[str, Any]] = []
    deadline = time.monotonic() + 10
    with live_client.websocket_connect("/live/stream") as ws:
        while not msgs or msgs[-1]["t"] < 0.5:
            assert time.monotonic() < deadline
            msgs.append(ws.receive_json())
    assert all(STREAM_KEYS <= set(m) for m in msgs)
    m = msgs[-1]
    assert m["t"] > 0.0 and m["track_id"] is None and m["controller"] == "mpc"
    for key, n in (("position", 3), ("velocity", 3), ("attitude_wxyz", 4),
                   ("reference_position", 3)):
        assert is_vector(m[key], n), key
    assert len(m["predicted"]) == 10 and all(is_vector(p, 3) for p in m["predicted"])
    assert len(m["reference_horizon"]) == 10
    assert isinstance(m["gates_passed"], int) and m["lap"] == 1 and m["crashed"] is False
    assert live_client.get("/live").json()["running"] is True


def test_switch_and_restart_while_running(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path / "d", live=True)
    with TestClient(create_app(settings)) as client:
        tid = post_track(client, TINY_TRACK)
        r = client.put("/live", json={"track_id": tid, "speed": 4})
        assert r.status_code == 200 and r.json()["running"] is True
        first = r.json()["flight"]
        seen: list[dict[str, Any]] = []
        deadline = time.monotonic() + 15
        with client.websocket_connect("/live/stream") as ws:
            while time.monotonic() < deadline:
                m = ws.receive_json()
                assert m["track_id"] == tid
                seen.append(m)
                if m["flight"] >= first + 1 and m["t"] > 0.2:
                    break
        done = [m for m in seen if m["flight"] == first and m["done"]]
        assert done and done[0]["finished"] and done[0]["gates_passed"] == 1
        restarted = [m for m in seen if m["flight"] == first + 1]
        assert restarted and restarted[0]["t"] < 0.2 and not restarted[0]["done"]


def _serve(settings: Settings) -> tuple[uvicorn.Server, threading.Thread, int]:
    config = uvicorn.Config(create_app(settings), host="127.0.0.1", port=0,
                            log_level="warning", lifespan="on", ws="websockets-sansio")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name="test-uvicorn")
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        assert time.monotonic() < deadline and thread.is_alive(), "server did not start"
        time.sleep(0.02)
    port = server.servers[0].sockets[0].getsockname()[1]
    return server, thread, port


Stream = list[tuple[float, dict[str, Any]]]


async def _subscribe(url: str, seconds: float, n: int) -> list[Stream]:
    """``n`` reading clients and one that never reads; per client (wall time, message)."""
    streams: list[Stream] = [[] for _ in range(n)]
    sockets = [await connect(url) for _ in range(n)]
    idle = await connect(url, max_queue=1, close_timeout=0.2)  # never reads

    async def read(i: int, end: float) -> None:
        while time.monotonic() < end:
            try:
                text = await asyncio.wait_for(sockets[i].recv(), max(0.01, end - time.monotonic()))
            except TimeoutError:
                break
            streams[i].append((time.monotonic(), json.loads(text)))

    await asyncio.sleep(0.3)  # everyone connected
    for s in sockets:  # drop what queued meanwhile
        while True:
            try:
                await asyncio.wait_for(s.recv(), 0.001)
            except TimeoutError:
                break
    end = time.monotonic() + seconds
    await asyncio.gather(*(read(i, end) for i in range(n)))
    for s in (*sockets, idle):
        await s.close()
    return streams


def test_ten_subscribers_keep_real_time_and_rate(tmp_path: Path) -> None:
    before = set(threading.enumerate())
    settings = Settings(data_dir=tmp_path / "srv", live=True, live_rate_hz=30.0)
    server, thread, port = _serve(settings)
    try:
        seconds = 4.0
        streams = asyncio.run(_subscribe(f"ws://127.0.0.1:{port}/live/stream", seconds, 10))
        stats = server.config.app.state.live.stats()  # type: ignore[attr-defined]
    finally:
        server.should_exit = True
        thread.join(20)
    assert not thread.is_alive()
    rates = [len(s) / seconds for s in streams]
    assert min(rates) >= 20.0, rates
    ratios = []
    for s in streams:
        flight = s[-1][1]["flight"]
        same = [(w, m["t"]) for w, m in s if m["flight"] == flight and not m["done"]]
        if len(same) < 30:  # a restart in the window: use the flight before it
            flight = s[0][1]["flight"]
            same = [(w, m["t"]) for w, m in s if m["flight"] == flight and not m["done"]]
        w, t = np.array(same).T
        ratios.append(float(np.polyfit(w - w[0], t, 1)[0]))  # slope of simulated on wall time
    print(f"\n10 subscribers: {min(rates):.1f}-{max(rates):.1f} messages/s each; simulated/wall "
          f"time {min(ratios):.3f}-{max(ratios):.3f}; live thread {stats}")
    assert all(0.9 <= r <= 1.1 for r in ratios), ratios
    assert stats["dropped_s"] < 0.1 * seconds
    assert leaked_threads(before) == []


def test_shutdown_is_prompt_and_leaks_no_threads(tmp_path: Path) -> None:
    before = set(threading.enumerate())
    client = TestClient(create_app(Settings(data_dir=tmp_path / "x", live=True)))
    with client:
        assert len(live_threads()) == 1
        with client.websocket_connect("/live/stream") as ws:
            ws.receive_json()
        t0 = time.perf_counter()
    assert time.perf_counter() - t0 < 2.0
    assert leaked_threads(before) == []


class _NoStore:
    def get(self, ident: str) -> Any:
        raise AssertionError("not used")


def test_stop_interrupts_the_restart_pause() -> None:
    live = LiveSession(_NoStore(), restart_delay_s=60.0)
    live._flight.sim.k = live._flight.sim.n_outer_max  # the flight is over: a long pause
    live.start()
    time.sleep(0.1)
    assert live.running
    t0 = time.perf_counter()
    live.stop()
    assert time.perf_counter() - t0 < 1.0 and not live.running and live_threads() == []
    live.stop()  # idempotent


def test_run_false_starts_no_thread_and_switch_works() -> None:
    live = LiveSession(_NoStore(), run=False)
    live.start()
    assert live_threads() == [] and not live.running
    status = live.switch(None, FlightSpec(controller="lqr", speed_mps=6.0))
    assert status["controller"] == "lqr" and status["speed"] == 6.0
    assert status["state"]["predicted"] == [] and status["state"]["t"] == 0.0
    live.stop()
