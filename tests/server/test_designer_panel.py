"""The designer's panel on a real viser server (port 0): every control posts what it says
(flight settings restart the flight, timing and planner options re-plan, gate edits change
the course and the scene), a refused value is named and reverted, and the live status and
plots are bounded ring buffers."""

from __future__ import annotations

import struct
import time
from collections.abc import Iterator

import numpy as np
import pytest

from trackdesigner.io.builtin import default_track
from trackdesigner.server.designer import Designer
from trackdesigner.server.designer.panel import (
    LIMITS_MODE,
    PLOT_POINTS,
    TIMING_MODES,
    Panel,
    status_text,
)

from .browsers import Browser
from .test_designer import drag


class Notes:
    """Records the panel's notifications."""

    def __init__(self) -> None:
        self.items: list[tuple[str, str, bool]] = []

    def __call__(self, client: object, title: str, message: str, error: bool) -> None:
        self.items.append((title, message, error))


def settle(d: Designer) -> None:
    assert d.editor is not None and d.editor.wait_idle(20.0)


def _started(fly: bool) -> Iterator[tuple[Designer, Panel, Notes]]:
    d = Designer(default_track(), port=0, fly=fly)
    d.start()
    assert d.panel is not None
    notes = Notes()
    d.panel.notify = notes
    yield d, d.panel, notes
    d.stop()


@pytest.fixture
def designer() -> Iterator[tuple[Designer, Panel, Notes]]:
    """Scene, planner and panel (no flight)."""
    yield from _started(False)


@pytest.fixture
def flying() -> Iterator[tuple[Designer, Panel, Notes]]:
    yield from _started(True)


def wait_for(cond, timeout_s: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return False


def test_the_panel_shows_the_design_spec(designer) -> None:
    d, p, _ = designer
    spec = d.editor.spec
    assert p.controller.value == "MPC" and p.mpc_horizon.value == spec.mpc_horizon == 10
    assert p.speed.value == spec.speed_mps and p.degree.value == "5"
    assert p.minimize.value == "snap" and p.timing.value == LIMITS_MODE  # the default timing
    assert p.track_name.value == d.track.name
    with Browser(d) as b:
        assert len(b.view.gate.options) == len(d.track.gates)
        assert b.view.gate_position.value == pytest.approx(d.track.gates[0].position)


def test_flight_settings_restart_the_flight_with_them(flying) -> None:
    d, p, _ = flying
    before = d.flight.current().number
    p.controller.value = "LQR"
    settle(d)
    assert d.editor.spec.controller == "lqr"
    assert wait_for(lambda: d.flight.current().controller.name == "lqr")
    assert d.flight.current().number > before
    assert p.mpc_horizon.disabled  # the MPC's settings do not apply to the LQR
    p.controller.value = "MPC"
    p.mpc_horizon.value = 20
    p.mpc_rate.value = 50.0
    settle(d)
    # Each field's change is its own spec (latest wins): wait for the flight with all three.
    assert wait_for(lambda: d.flight.current().controller.name == "mpc"
                    and d.flight.current().controller.horizon_steps == 20
                    and abs(d.flight.current().controller.dt_s - 0.02) < 1e-9)


def test_wind_drag_and_vehicle_reach_the_spec(designer) -> None:
    d, p, _ = designer
    p.wind.value = (2.0, -1.0, 0.0)
    p.gusts.value = 0.5
    p.drag.value = False
    p.observer.value = False
    p.vehicle.value = "crazyflie"
    p.speed.value = 1.5
    settle(d)
    spec = d.editor.spec
    assert spec.wind.mean_mps == (2.0, -1.0, 0.0) and spec.wind.gust_std_mps == 0.5
    assert not spec.drag_compensation and spec.vehicle == "crazyflie"
    assert not spec.disturbance_observer
    assert d.editor.latest().plan.vehicle.name.lower().startswith("crazyflie")


def test_optimised_timing_meets_the_lap_time_knob(designer) -> None:
    d, p, _ = designer
    p.lap_time.value = 33.0
    p.timing.value = TIMING_MODES[2]
    settle(d)
    assert d.editor.spec.optimize and d.editor.spec.lap_time_s == 33.0
    traj = d.editor.latest().plan.trajectory  # the lap: to the last passage (then it brakes)
    assert traj.gate_times_s[-1] == pytest.approx(33.0, rel=1e-6)
    assert traj.duration_s > traj.gate_times_s[-1]
    assert p.lap_time.visible and not p.speed.visible
    p.timing.value = TIMING_MODES[0]
    p.speed.value = 6.0
    settle(d)
    assert not d.editor.spec.optimize
    assert d.editor.latest().plan.trajectory.duration_s > 33.0  # slower than 8 m/s


def test_planner_options_replan(designer) -> None:
    d, p, _ = designer
    cost_snap = d.editor.latest().plan.trajectory
    p.degree.value = "7"
    p.within.value = True
    settle(d)
    o = d.editor.spec.planner
    assert o.degree == 7 and o.within_opening
    traj = d.editor.latest().plan.trajectory
    assert traj.degree == 7 and traj is not cost_snap
    p.degree.value = "3"  # snap is not a derivative of a cubic: the highest one is taken
    settle(d)
    assert d.editor.spec.planner.degree == 3 and d.editor.spec.planner.minimize == 2
    assert p.minimize.value == "acceleration"


def test_a_refused_setting_is_named_and_reverted(designer) -> None:
    d, p, notes = designer
    p.mpc_horizon.value = 0  # the browser's min is 1, a script could still send 0
    settle(d)
    assert notes.items and "horizon" in notes.items[-1][1]
    assert p.mpc_horizon.value == 10 and d.editor.spec.mpc_horizon == 10
    p.timing.value = TIMING_MODES[0]  # constant speed
    settle(d)
    p.speed.value = 0.6  # plans, but the flight would be far too long for the server
    settle(d)
    assert d.errors and "would last" in d.errors[-1]
    assert d.editor.spec.speed_mps == 8.0 and p.speed.value == 8.0


def test_gate_buttons_edit_the_course_and_the_scene(designer) -> None:
    d, _, _ = designer
    n = len(d.track.gates)
    with Browser(d) as b:
        v = b.view
        v.select(3)
        v.order_buttons.value = "Add after"
        settle(d)
        track = d.editor.latest().track
        assert len(track.gates) == n + 1 and len(d.scene.gizmos) == n + 1
        assert len(v.gate.options) == n + 1 and v.gate.value == v.gate.options[4]
        assert d.scene.selected(b.client_id) == 4  # its handles on the new gate
        new = track.gates[4]
        v.order_buttons.value = "Up"
        settle(d)
        assert d.editor.latest().track.gates[3].position == new.position
        v.order_buttons.value = "Delete"
        settle(d)
        gates = d.editor.latest().track.gates
        assert new.position not in [g.position for g in gates] and len(gates) == n
        assert [g.position for g in gates] == [g.position for g in d.track.gates]


def test_numeric_gate_edits_move_the_gizmo(designer) -> None:
    d, _, _ = designer
    with Browser(d) as b:
        v = b.view
        v.select(2)
        v.gate_position.value = (1.0, 2.0, 4.0)
        v.gate_angles.value = (45.0, 10.0, 0.0)
        v.gate_size.value = (2.0, 1.2)
        settle(d)
        g = d.editor.latest().track.gates[2]
        assert g.position == (1.0, 2.0, 4.0) and (g.width_m, g.height_m) == (2.0, 1.2)
        np.testing.assert_allclose(g.yaw_pitch_roll_deg, (45.0, 10.0, 0.0), atol=1e-9)
        np.testing.assert_allclose(d.scene.gizmos[2].position, (1.0, 2.0, 4.0))
        np.testing.assert_allclose(d.scene.gizmos[2].wxyz, g.quaternion_wxyz, atol=1e-9)
        own = d.scene._selected[b.client_id].gizmo  # the browser's handles went along
        np.testing.assert_allclose(own.position, (1.0, 2.0, 4.0))


def test_a_refused_gate_edit_is_named_and_reverted(designer) -> None:
    d, _, notes = designer
    with Browser(d) as b:
        v = b.view
        v.select(1)
        old = d.editor.latest().track.gates[1]
        v.gate_size.value = (0.0, 1.0)
        settle(d)
        assert notes.items == [] and d.errors and "width" in d.errors[-1]
        assert d.editor.latest().track.gates[1] == old
        assert v.gate_size.value == (old.width_m, old.height_m)


def test_dragging_the_selected_gate_updates_its_fields(designer) -> None:
    """A browser drags its own gizmo variant (the selected gate's handles); the move reaches
    the track, its fields and the shared gizmo the other browsers see."""
    from trackdesigner.server.designer import gizmo_name
    from trackdesigner.server.designer.protocol import gizmo_update

    d, _, _ = designer
    with Browser(d) as b:
        v = b.view
        v.gate.value = v.gate.options[5]  # picked in the dropdown
        assert d.scene.selected(b.client_id) == 5
        target = np.array(d.track.gates[5].position) + np.array([0.0, 0.0, 1.0])
        b.send(gizmo_update(gizmo_name(5), target, d.track.gates[5].quaternion_wxyz,
                            owner=b.client_id))
        assert wait_for(lambda: d.editor.latest().track.gates[5].position
                        == pytest.approx(tuple(target)))
        settle(d)
        assert v.gate_position.value == pytest.approx(tuple(target), abs=1e-4)
        np.testing.assert_allclose(d.scene.gizmos[5].position, target)


def test_each_browser_selects_its_own_gate(designer) -> None:
    """Selection is per browser: one picking a gate leaves the other's selection, fields
    and handles alone; clicking a gate's opening selects it; a browser that leaves is
    forgotten."""
    d, _, _ = designer
    with Browser(d) as a, Browser(d) as b:
        a.view.gate.value = a.view.gate.options[3]
        assert (d.scene.selected(a.client_id), d.scene.selected(b.client_id)) == (3, 0)
        assert b.view.gate.value == b.view.gate.options[0]
        assert b.view.gate_position.value == pytest.approx(d.track.gates[0].position)
        d._gate_clicked(b.client_id, 7)  # what a click on gate 7's pane calls
        assert (d.scene.selected(a.client_id), d.scene.selected(b.client_id)) == (3, 7)
        assert b.view.gate_position.value == pytest.approx(d.track.gates[7].position)
        left = a.client_id
    assert wait_for(lambda: d.view(left) is None and d.scene.selected(left) is None)


def test_track_name_edit(designer) -> None:
    d, p, _ = designer
    p.track_name.value = "Renamed"
    settle(d)
    assert d.editor.latest().track.name == "Renamed"
    assert "Renamed" in d._status.content


def test_play_pause_speed_up_and_reset(flying) -> None:
    d, p, _ = flying
    assert wait_for(lambda: d.flight.latest().data["t"] > 0.3)
    p.play.value = True  # a click
    assert d.flight.paused and p.play.label == "Play"
    t = d.flight.latest().data["t"]
    time.sleep(0.4)
    assert d.flight.latest().data["t"] == t
    p.play.value = True
    assert not d.flight.paused and p.play.label == "Pause"
    p.time_scale.value = "4x"
    assert d.flight.time_scale == 4.0
    number = d.flight.current().number
    p.reset.value = True
    assert wait_for(lambda: d.flight.current().number > number)
    assert d.flight.latest().data["t"] < 1.0


def _message(t: float, flight: int = 1, **extra) -> dict:
    base = {"t": t, "flight": flight, "position_error_m": 0.01, "speed_mps": 5.0,
            "thrust_n": 10.0, "crashed": False, "crash_reason": None, "finished": False,
            "gates_passed": 2, "gates_total": 15, "lap_times_s": (), "track_name": "x",
            "controller": "mpc", "lap": 1, "laps": 1, "paused": False, "time_scale": 1.0}
    return {**base, **extra}


def test_plots_are_ring_buffers_and_crashes_are_notified_once(designer) -> None:
    _, p, notes = designer
    for k in range(3 * PLOT_POINTS):
        p.update_live(_message(0.05 * k))
    assert len(p._plot) == PLOT_POINTS
    t, err = p.plot_error.data
    assert len(t) <= PLOT_POINTS and t[-1] == pytest.approx(0.05 * (3 * PLOT_POINTS - 1))
    assert np.all(np.diff(t) > 0) and np.allclose(err, 0.01)
    assert p.plot_speed.data[1][-1] == 5.0 and p.plot_thrust.data[1][-1] == 10.0
    for _ in range(3):
        p.update_live(_message(80.0, crashed=True, crash_reason="gate_frame",
                               crash_detail="the frame of G4"))
    crashes = [n for n in notes.items if n[0] == "Crash"]
    assert len(crashes) == 1 and crashes[0][2]  # once, as an error
    assert crashes[0][1].startswith("Hit the frame of G4 at 80.0 s")
    assert "gate_frame" not in crashes[0][1]  # in words, not the raw name
    p.update_live(_message(0.1, flight=2))  # a new flight: the plots start over
    assert len(p._plot) == 1


def test_crash_words_say_what_happened() -> None:
    from trackdesigner.server.designer.panel import crash_words

    assert crash_words({"crash_reason": "obstacle", "crash_detail": "pole 2"}) == "hit pole 2"
    assert crash_words({"crash_reason": "ground", "crash_detail": "the ground"}) == \
        "hit the ground"
    assert crash_words({"crash_reason": "out_of_bounds",
                        "crash_detail": "the arena's bounds"}) == "left the arena's bounds"
    text = status_text(_message(3.0, crashed=True, crash_reason="gate_frame",
                                crash_detail="the frame of G1"))
    assert "crashed: hit the frame of G1" in text


def test_status_text_shows_lap_timer_and_gates() -> None:
    text = status_text(_message(25.0, gates_passed=15, lap_times_s=(20.0,), lap=2, laps=2))
    assert "Gates 15/15" in text and "lap time **5.00 s**" in text and "Lap 2/2" in text
    assert "20.00 s" in text
    assert "paused" in status_text(_message(1.0, paused=True))


def test_the_live_flight_feeds_the_plots(flying) -> None:
    _, p, _ = flying
    assert wait_for(lambda: len(p._plot) >= 5)
    t, thrust = p.plot_thrust.data
    assert np.all(thrust > 0) and np.all(np.diff(t) > 0)
    assert "Gates" in p.status.content


def test_the_replay_buffer_for_new_browsers_stays_bounded(flying) -> None:
    """What viser keeps to replay to a browser that connects (the whole scene, once) does not
    grow with the session: a node's newer update replaces the older one."""
    d, _, _ = flying
    buffer = d.server._websock_server.get_message_buffer()
    assert wait_for(lambda: d.frames > 20)
    target = np.array(d.track.gates[4].position)
    for k in range(30):
        drag(d, 4, target + np.array([0.0, 0.02 * k, 0.0]))
    settle(d)
    first = len(buffer.message_from_id)
    frames = d.frames
    for k in range(60):
        drag(d, 4, target + np.array([0.0, 0.02 * k, 0.1]))
        time.sleep(0.01)
    settle(d)
    assert wait_for(lambda: d.frames > frames + 40)
    assert len(buffer.message_from_id) <= first + 5


def test_two_browsers_share_the_design_and_a_late_one_gets_the_whole_scene(designer) -> None:
    """An edit sent by one websocket client reaches the other; a client connecting later
    receives the moved gizmo and the new spline in its first frames."""
    import asyncio

    import viser
    from websockets.asyncio.client import connect

    from trackdesigner.server.designer import gizmo_name
    from trackdesigner.server.designer.protocol import gizmo_update

    from .test_designer import CAMERA, _frame_text

    d, _, _ = designer
    gate = d.track.gates[6]
    q = [float(x) for x in gate.quaternion_wxyz]
    moved = np.array(gate.position) + np.array([0.0, 0.0, 1.234])
    url = f"ws://127.0.0.1:{d.port}"
    proto = [f"viser-v{viser.__version__}"]

    async def client(received: list[bytes], ready: asyncio.Event) -> asyncio.Task:
        ws = await connect(url, subprotocols=proto, max_size=None)

        async def drain() -> None:
            async for raw in ws:
                received.append(_frame_text(raw))
                ready.set()

        task = asyncio.create_task(drain())
        await ws.send(CAMERA)
        return ws, task

    async def run() -> tuple[bytes, bytes]:
        a_rx: list[bytes] = []
        b_rx: list[bytes] = []
        a_ready, b_ready = asyncio.Event(), asyncio.Event()
        a, a_task = await client(a_rx, a_ready)
        b, b_task = await client(b_rx, b_ready)
        await asyncio.wait_for(a_ready.wait(), 10)
        await asyncio.wait_for(b_ready.wait(), 10)
        await asyncio.sleep(0.5)
        n_b = len(b_rx)
        before = d.scene.spline.points.copy()
        await a.send(gizmo_update(gizmo_name(6), moved, q))
        deadline = time.monotonic() + 10
        while np.array_equal(d.scene.spline.points, before) or not d.editor.wait_idle(0.01):
            assert time.monotonic() < deadline, "no re-plan"
            await asyncio.sleep(0.01)
        await asyncio.sleep(0.5)
        to_b = b"".join(b_rx[n_b:])
        late_rx: list[bytes] = []
        late_ready = asyncio.Event()
        late, late_task = await client(late_rx, late_ready)
        await asyncio.wait_for(late_ready.wait(), 10)
        await asyncio.sleep(1.0)
        for ws, task in ((a, a_task), (b, b_task), (late, late_task)):
            task.cancel()
            await ws.close()
        return to_b, b"".join(late_rx)

    to_b, late = asyncio.run(run())
    assert b"/spline" in to_b  # the other browser got the new spline (arrays travel as
    assert b"/spline" in late  # raw buffers after the msgpack part, not compared here)
    assert gizmo_name(6).encode() in late
    # msgpack floats are big-endian float64: the late browser's gizmo is at the moved pose
    assert struct.pack(">d", float(moved[2])) in late


def test_colour_by_speed_keeps_the_red_parts(designer) -> None:
    from trackdesigner.server.designer.scene import GREEN, RED

    d, p, _ = designer
    p.timing.value = TIMING_MODES[0]  # constant speed
    p.speed.value = 14.0  # breaks the racer's limits somewhere
    settle(d)
    snap = d.editor.latest()
    assert snap.feasibility is not None and not snap.feasibility.feasible
    colours = np.asarray(d.scene.spline.colors)[:, 0]
    red = np.all(colours == RED, axis=1)
    assert red.any() and np.all(colours[~red] == GREEN)
    p.by_speed.value = True
    coloured = np.asarray(d.scene.spline.colors)[:, 0]
    assert np.array_equal(np.all(coloured == RED, axis=1), red)  # still red where it was
    others = coloured[~red]
    assert len({tuple(c) for c in others}) > 20  # a gradient, not one colour
    p.by_speed.value = False
    assert np.array_equal(np.asarray(d.scene.spline.colors)[:, 0], colours)


def test_the_designer_and_the_rest_api_share_the_store_handed_to_both(tmp_path) -> None:
    """``trackdesigner serve`` makes one store and hands it to the designer and the app: a
    track saved from the Files panel is a REST track, and ``PUT /live`` flies a stored one."""
    from fastapi.testclient import TestClient

    from trackdesigner.server.api.app import create_app
    from trackdesigner.server.api.settings import Settings
    from trackdesigner.server.api.store import TrackStore

    store = TrackStore(tmp_path / "tracks")
    d = Designer(default_track(), port=0, store=store)
    d.start()
    try:
        assert d.flight is not None and d.flight.store is store
        assert d.files is not None and "not available" not in d.files.store_status.content
        app = create_app(Settings(data_dir=tmp_path / "other", live=False),
                         live_session=d.flight, store=store)
        with TestClient(app) as client:
            assert d.panel is not None
            d.panel.track_name.value = "Saved from the panel"
            settle(d)
            ident = d.files.save_to_store(None)
            assert ident is not None and d.files.store_id == ident
            body = client.get(f"/tracks/{ident}").json()
            assert body["name"] == "Saved from the panel"
            assert len(body["gates"]) == len(d.track.gates)
            r = client.put("/live", json={"track_id": ident, "controller": "lqr"})
            assert r.status_code == 200, r.text
            assert r.json()["track_name"] == "Saved from the panel"
            assert d.editor is not None and d.editor.latest().track.name == "Saved from the panel"
        assert not (tmp_path / "other" / "tracks").exists()  # no second store was made
    finally:
        d.stop()


def test_without_a_store_the_panel_and_put_live_say_so(flying) -> None:
    from trackdesigner.server.api.errors import Conflict

    d, _, _ = flying
    assert d.files is not None and "not available" in d.files.store_status.content
    assert d.flight is not None
    with pytest.raises(Conflict, match="no track store"):
        d.flight.switch("0123456789abcdef0123456789abcdef", d.editor.spec)



def test_a_drag_while_paused_reaches_the_paused_flight_at_once(flying) -> None:
    d, p, _ = flying
    assert wait_for(lambda: d.flight.latest().data["t"] > 0.5)
    p.play.value = True
    assert d.flight.paused
    t = d.flight.latest().data["t"]
    retargets = d.flight.retargets
    target = np.array(d.track.gates[9].position) + np.array([0.0, 1.0, 0.5])
    drag(d, 9, target)
    settle(d)
    assert wait_for(lambda: d.flight.retargets > retargets)
    flown = d.flight.current().plan.track.gates[9].position
    np.testing.assert_allclose(flown, target)
    assert d.flight.paused and abs(d.flight.latest().data["t"] - t) < 0.06  # still paused


def test_the_drone_keeps_flying_through_a_continuous_drag(flying) -> None:
    """A drag sends updates faster than the MPC steps (20 Hz); each re-timing keeps the
    clock's phase, so the flight goes on instead of waiting a step after every update."""
    d, _, _ = flying
    assert wait_for(lambda: d.flight.latest().data["t"] > 1.0)
    target = np.array(d.track.gates[8].position)
    t0, wall0, retargets = d.flight.current().sim.t, time.monotonic(), d.flight.retargets
    for k in range(60):
        drag(d, 8, target + np.array([0.0, 0.01 * k, 0.0]))
        time.sleep(0.03)
    settle(d)
    flown, wall = d.flight.current().sim.t - t0, time.monotonic() - wall0
    assert d.flight.retargets - retargets >= 10
    assert flown > 0.3 * wall, (flown, wall)


def test_reordering_gates_starts_the_flight_over_moving_one_does_not(flying) -> None:
    d, _, _ = flying
    assert wait_for(lambda: d.flight.latest().data["t"] > 0.5)
    number = d.flight.current().number
    with Browser(d) as b:
        p = b.view
        p.select(4)
        p.gate_position.value = tuple(np.array(d.track.gates[4].position)
                                      + np.array([0, 0.5, 0]))
        settle(d)
        assert wait_for(lambda: d.flight.current().plan.track.gates[4].position
                        == d.editor.latest().track.gates[4].position)
        assert d.flight.current().number == number  # re-timed, flying on
        p.order_buttons.value = "Down"
    settle(d)
    assert wait_for(lambda: d.flight.current().number > number)
    moved = d.editor.latest().track.gates[5]  # gate 5 went down a place, renumbered
    assert d.flight.current().plan.track.gates[5].position == moved.position


def _drag_from_start(d: Designer, i: int, position: np.ndarray) -> None:
    """A browser's whole drag: a "start" event, then the update with the new pose."""
    import viser

    handle = d.scene.gizmos[i]
    for phase in ("start", "update"):
        if phase == "update":
            handle.position = np.asarray(position, dtype=float)
        event = viser.TransformControlsEvent(client=None, client_id=None, target=handle,
                                             phase=phase)
        for cb in handle._impl_aux.update_cb:
            cb(event)


def test_undo_and_redo_walk_the_tracks_history(designer) -> None:
    d, p, notes = designer
    original = d.editor.latest().track
    p.history.value = "Undo"
    assert notes.items[-1][0] == "Nothing to undo"
    moved = np.array(original.gates[3].position) + np.array([0.0, 0.0, 1.0])
    _drag_from_start(d, 3, moved)
    settle(d)
    with Browser(d) as b:
        b.view.select(3)
        b.view.order_buttons.value = "Add after"
        settle(d)
    added = d.editor.latest().track
    assert len(added.gates) == len(original.gates) + 1
    p.history.value = "Undo"  # the gate added
    settle(d)
    after_drag = d.editor.latest().track
    assert len(after_drag.gates) == len(original.gates) and len(d.scene.gizmos) == 15
    np.testing.assert_allclose(after_drag.gates[3].position, moved)
    p.history.value = "Undo"  # the drag
    settle(d)
    assert d.editor.latest().track == original
    np.testing.assert_allclose(d.scene.gizmos[3].position, original.gates[3].position)
    assert not d.editor.can_undo
    p.history.value = "Redo"
    p.history.value = "Redo"
    settle(d)
    assert d.editor.latest().track == added
    p.history.value = "Undo"
    settle(d)
    p.track_name.value = "A new change"  # clears what could be redone
    settle(d)
    assert not d.editor.can_redo and d.editor.can_undo


def test_undo_after_opening_a_file_returns_to_the_previous_track(designer) -> None:
    from trackdesigner.core.track.model import Gate, Track

    d, _, _ = designer
    original = d.editor.latest().track
    other = Track(name="line", gates=tuple(Gate(position=(8.0 * i, 0.0, 2.0), name=f"L{i}")
                                         for i in range(4)))
    d.open_track(other)
    assert d.editor.latest().track.name == "line" and len(d.scene.gizmos) == 4
    assert d.editor.undo()
    settle(d)
    assert d.editor.latest().track == original and len(d.scene.gizmos) == 15


def test_the_panel_follows_a_pause_and_speed_up_from_the_rest_api(flying) -> None:
    d, p, _ = flying
    d.flight.pause()
    d.flight.set_time_scale(2.0)
    assert wait_for(lambda: p.play.label == "Play" and p.time_scale.value == "2x")
    assert d.flight.time_scale == 2.0  # showing it did not post it back as a change
    d.flight.resume()
    assert wait_for(lambda: p.play.label == "Pause")


def test_laps_closed_loop_and_start_pose(designer) -> None:
    d, p, notes = designer
    p.laps.value = 2
    settle(d)
    assert d.editor.latest().track.laps == 2
    lap1 = d.editor.latest().plan.trajectory.duration_s
    p.closed.value = False  # two laps need a closed loop: refused, named, shown again
    settle(d)
    assert d.errors and "laps" in d.errors[-1]
    assert d.editor.latest().track.closed and p.closed.value
    p.laps.value = 1
    p.closed.value = False
    settle(d)
    track = d.editor.latest().track
    assert not track.closed and track.laps == 1
    assert d.editor.latest().plan.trajectory.duration_s < lap1
    p.has_start.value = False
    settle(d)
    assert d.editor.latest().track.start is None and p.start_position.disabled
    p.has_start.value = True  # the offered start: under the trajectory's first point
    settle(d)
    start = d.editor.latest().track.start
    assert start is not None and start.position[2] == 0.0
    p.start_yaw.value = 90.0
    settle(d)
    assert d.editor.latest().track.start.yaw_rad == pytest.approx(np.pi / 2)
    p.start_position.value = (0.0, 0.0, -1.0)
    assert notes.items[-1][2] and "z must be >= 0" in notes.items[-1][1]
    assert p.start_position.value[2] == 0.0


def test_follow_the_drone_moves_only_that_browsers_camera(flying) -> None:
    d, _, _ = flying
    with Browser(d) as a, Browser(d) as b:
        b_before = np.array(b.client.camera.position)
        a.view.follow.value = True
        time.sleep(2.0)
        eye, target = np.array(a.client.camera.position), np.array(a.client.camera.look_at)
        drone = np.array(d.scene.drone.position)
        a.view.follow.value = False
        np.testing.assert_allclose(b.client.camera.position, b_before)  # b was not moved
    gate_m = d.scene.scale.gate_m  # 1.5 m: 6 m behind, 2.5 m above
    assert np.linalg.norm(target - drone) < 8.0  # looking at the drone (a little ahead)
    assert 2 * gate_m < np.linalg.norm(eye - drone) < 8 * gate_m
    assert eye[2] > drone[2] + gate_m  # behind, above


def test_a_non_finite_gizmo_pose_is_refused_by_name(designer) -> None:
    d, _, _ = designer
    before = d.editor.latest().track
    drag(d, 2, np.array([np.nan, 0.0, 1.0]))
    settle(d)
    assert d.errors and d.errors[-1].startswith("gate 2: position")
    assert d.editor.latest().track.gates[2] == before.gates[2]
