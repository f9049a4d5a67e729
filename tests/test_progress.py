"""Issue 23: no long step is silent (the status line, the planning's status callback, the
sweep's heartbeat), a flight's figures exclude the simulator's start-up, and a server's
shutdown does not wait for a compiling live flight."""

from __future__ import annotations

import io
import json
import threading
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from trackdesigner.app.warmup import StartUp, _CompileWatch
from trackdesigner.cli import main
from trackdesigner.cli.status import StatusLine


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_the_status_line_shows_the_latest_message_every_period_with_the_time() -> None:
    clock, out = FakeClock(), io.StringIO()
    line = StatusLine(out, tty=False, every_s=2.0, clock=clock, heartbeat=False, first="start",
                      first_s=2.0)
    line("round 1")
    clock.t += 1.0
    line("round 2")  # quicker than a period: nothing yet
    assert out.getvalue() == "" and line.shown == 0
    clock.t += 1.5
    line.tick()  # the heartbeat: due now, with the latest message and the time so far
    assert out.getvalue() == "round 2 (2 s)\n"
    clock.t += 1.0
    line.tick()
    assert line.shown == 1  # not due again yet
    clock.t += 5.0  # a long silent step (no callback): the heartbeat still shows
    line.tick()
    assert out.getvalue().splitlines() == ["round 2 (2 s)", "round 2 (8 s)"]
    line.close()


def test_the_first_showing_comes_sooner_than_the_period() -> None:
    clock, out = FakeClock(), io.StringIO()
    line = StatusLine(out, tty=False, every_s=3.0, clock=clock, heartbeat=False,
                      first="planning", first_s=1.0)
    clock.t += 0.5
    line.tick()
    assert line.shown == 0  # a quick step shows nothing
    clock.t += 0.5
    line.tick()
    assert out.getvalue() == "planning (1 s)\n"
    clock.t += 2.0
    line.tick()
    assert line.shown == 1  # then once a period
    clock.t += 1.0
    line.tick()
    assert line.shown == 2


def test_on_a_terminal_the_status_line_is_redrawn_and_cleared() -> None:
    clock, out = FakeClock(), io.StringIO()
    line = StatusLine(out, tty=True, every_s=2.0, clock=clock, heartbeat=False)
    line("a longer message")
    clock.t += 2.0
    line("short")
    line.close()
    text = out.getvalue()
    assert text.startswith("\rshort (2 s)") and "\n" not in text
    assert text.endswith("\r" + " " * len("short (2 s)") + "\r")  # cleared


def test_the_heartbeat_thread_shows_a_step_that_never_calls_back() -> None:
    out = io.StringIO()
    shown = threading.Event()

    class Stream(io.StringIO):
        def flush(self) -> None:
            shown.set()

    stream = Stream()
    with StatusLine(stream, tty=False, every_s=0.05, first="compiling"):
        assert shown.wait(60.0)  # a state, not a time: the thread printed by itself
    assert stream.getvalue().startswith("compiling (")
    assert out.getvalue() == ""


def test_the_planning_reports_every_round_of_the_within_limits_timing() -> None:
    from trackdesigner.core.planning.minsnap import PlannerOptions
    from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
    from trackdesigner.core.vehicle.params import get_vehicle
    from trackdesigner.io.builtin import default_track

    messages: list[str] = []
    result = plan_trajectory(default_track(), PlannerOptions(hover=True),
                             TimingSpec(mode="limits"), limits=get_vehicle("racer").limits,
                             status=messages.append)
    assert result.limits_timing is not None
    rounds = [m for m in messages if m.startswith("within-limits timing: round")]
    assert len(rounds) >= result.limits_timing.iterations >= 1
    assert rounds[0].startswith("within-limits timing: round 1/")
    first_round = messages.index(rounds[0])
    assert any(m.startswith("fastest constant speed: probe") for m in messages[:first_round])
    assert messages[-1] == "checking the trajectory against the limits"


def test_the_compile_watch_times_the_outermost_compiles_and_names_our_kernels() -> None:
    seen: list[str] = []
    watch = _CompileWatch(seen.append)

    def event(module: str, name: str) -> Any:
        fn = SimpleNamespace(__module__=module, __name__=name)
        return SimpleNamespace(data={"dispatcher": SimpleNamespace(py_func=fn)})

    watch.on_start(event("trackdesigner.core.vehicle.inner", "run_inner"))
    watch.on_start(event("numba.np.arrayobj", "impl"))  # numba's own: not named
    watch.on_start(event("trackdesigner.core.sim.referee", "_local"))
    watch.on_end(None)
    watch.on_end(None)
    assert watch.depth == 1 and watch.total_s == 0.0  # the outermost compile goes on
    watch.on_end(None)
    assert watch.depth == 0 and watch.total_s > 0.0
    assert seen == watch.names == ["inner.run_inner", "referee._local"]


def test_simulate_reports_the_start_up_apart_from_the_flight(
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """The kernels are warmed before the flight's clock starts: the flight itself finds
    them loaded, and its real-time factor is its own; the start-up (and the compile inside
    it) come as their own keys."""
    import trackdesigner.app.warmup as warmup
    from trackdesigner.core.sim import simulation
    from trackdesigner.core.vehicle import inner

    events: list[str] = []
    real_warm_up, real_run = warmup.warm_up, simulation.Simulation.run

    def warm_up(*args: Any, **kwargs: Any) -> StartUp:
        real_warm_up(*args, **kwargs)
        events.append("warm-up")
        return StartUp(123.0, 120.0, ("inner.run_inner",))  # the figures reported as given

    def run(self: simulation.Simulation, *args: Any, **kwargs: Any) -> Any:
        loaded = bool(inner.run_inner.overloads) and bool(simulation._lqr_batch.overloads)
        events.append(f"run loaded={loaded}")
        return real_run(self, *args, **kwargs)

    monkeypatch.setattr(warmup, "warm_up", warm_up)
    monkeypatch.setattr(simulation.Simulation, "run", run)
    assert main(["simulate", "--speed", "6", "--duration", "4", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert events[-2:] == ["warm-up", "run loaded=True"]  # the flight flew warm
    assert m["startup_s"] == 123.0 and m["compile_s"] == 120.0
    assert m["realtime_factor"] == pytest.approx(m["sim_time_s"] / m["wall_time_s"])
    assert m["wall_time_s"] < m["startup_s"]  # the start-up is not in the flight's time


def test_simulate_prints_the_start_up(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--speed", "6", "--duration", "2"]) == 0
    out = capsys.readouterr().out
    assert "start-up before it" in out


def test_a_shutdown_does_not_wait_for_a_compiling_live_flight(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """The live thread may be compiling (nothing interrupts that): the API's shutdown
    waits for it at most ``SHUTDOWN_JOIN_S`` (the thread is a daemon)."""
    from fastapi.testclient import TestClient

    from trackdesigner.server.api import live
    from trackdesigner.server.api.app import create_app
    from trackdesigner.server.api.settings import Settings

    release = threading.Event()
    waits: list[float] = []
    real_stop = live.LiveSession.stop

    def stuck_loop(self: live.LiveSession) -> None:
        release.wait(120.0)  # a compile: the stop event is not looked at

    def stop(self: live.LiveSession, timeout_s: float = live.JOIN_TIMEOUT_S) -> None:
        waits.append(timeout_s)
        thread = self._thread
        real_stop(self, timeout_s)
        assert thread is not None and thread.is_alive()  # it did not wait for the compile
        release.set()

    monkeypatch.setattr(live.LiveSession, "_loop", stuck_loop)
    monkeypatch.setattr(live.LiveSession, "stop", stop)
    with TestClient(create_app(Settings(data_dir=tmp_path))) as client:
        assert client.get("/health").status_code == 200
    assert waits == [live.SHUTDOWN_JOIN_S] and live.SHUTDOWN_JOIN_S <= 2.0


def test_serve_stopped_during_the_first_compile_exits_without_waiting_for_it(
        tmp_path: Path) -> None:
    """Ctrl-C while the live flight compiles the simulator on an empty cache: the server
    stops cleanly (exit 0, "stopped") and does not wait for the compile to finish (the
    cache is still incomplete after it exited), leaving no half-written cache file."""
    import os
    import signal
    import subprocess
    import sys

    cache = tmp_path / "numba"
    cache.mkdir()
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "NUMBA_CACHE_DIR": str(cache)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "trackdesigner.cli", "serve", "--headless", "--api-port", "0",
         "--data-dir", str(tmp_path / "data")], stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, env=env)
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("live flight stream"):
                break
        import time

        deadline = time.monotonic() + 300
        while not any(cache.rglob("*.nbi")):  # the live flight's compile is under way
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        out = proc.stdout.read()
        assert proc.wait(timeout=120) == 0, out
        assert "stopped" in out and "Traceback" not in out, out
    finally:
        if proc.poll() is None:
            proc.kill()
    check = subprocess.run(
        [sys.executable, "-c", "from trackdesigner.app.warmup import kernels_cached; "
         "print(kernels_cached())"], env=env, capture_output=True, text=True, timeout=120)
    assert check.stdout.strip() == "False", check  # it did not wait for the compile
    assert not list(cache.rglob("*.tmp.*"))


def test_status_shows_with_json_only_on_a_terminal(monkeypatch) -> None:
    """--json keeps a script's stderr quiet; at a terminal a person is never left in silence."""
    import argparse
    import io

    from trackdesigner.cli.commands import shows_status

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr("sys.stderr", io.StringIO())
    assert shows_status(argparse.Namespace(json=False))
    assert not shows_status(argparse.Namespace(json=True))
    monkeypatch.setattr("sys.stderr", Tty())
    assert shows_status(argparse.Namespace(json=True))
