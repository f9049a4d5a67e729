"""The 3D designer on a real viser server (port 0): the scene nodes, gizmo moves re-planning
(latest wins), a failing solve keeping the last good spline, the flight switching onto a new
trajectory without a reference jump, and a clean stop."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import viser

from trackdesigner.app.flight import FlightSpec, Plan, build_controller, new_simulation, plan_flight
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.sim.retime import BLEND_S, closest_time, retime
from trackdesigner.core.track.edits import move_gate
from trackdesigner.core.track.model import Track
from trackdesigner.core.vehicle.params import get_vehicle
from trackdesigner.io.builtin import default_track
from trackdesigner.server.api.live import LiveSession
from trackdesigner.server.designer import DESIGNER_THREADS, Designer, gizmo_name
from trackdesigner.server.designer.protocol import camera_message, frame_payload, gizmo_update
from trackdesigner.server.designer.scene import SPLINE_SAMPLES, spline_geometry

NODES = {"/ground", "/start", "/spline", "/drone", "/drone/body", "/drone/arms", "/trail",
         "/mpc/predicted", "/mpc/reference"}


def node_names(server: viser.ViserServer) -> set[str]:
    """The scene's node names (viser 1.x keeps a handle per name)."""
    return set(server.scene._handle_from_node_name)


def drag(designer: Designer, i: int, position: np.ndarray, wxyz: np.ndarray | None = None
         ) -> None:
    """What viser does on a browser's gizmo update: set the handle's pose, fire the callbacks."""
    assert designer.scene is not None
    handle = designer.scene.gizmos[i]
    handle.position = np.asarray(position, dtype=float)
    if wxyz is not None:
        handle.wxyz = np.asarray(wxyz, dtype=float)
    event = viser.TransformControlsEvent(client=None, client_id=None, target=handle,
                                         phase="update")
    for cb in handle._impl_aux.update_cb:
        cb(event)


def designer_threads() -> list[str]:
    return [t.name for t in threading.enumerate() if t.name in DESIGNER_THREADS and t.is_alive()]


def expected_spline(track: Track) -> np.ndarray:
    """The spline geometry of ``track`` planned from scratch (a fresh planner, the designer's
    default spec: timing within the racer's limits)."""
    plan = plan_flight(track, FlightSpec())
    return spline_geometry(plan.trajectory, plan.feasibility)[0]


def test_scene_has_a_gizmo_per_gate_the_spline_and_the_drone(flying: Designer) -> None:
    assert flying.server is not None and flying.scene is not None
    assert flying.port > 0 and flying.port == flying.server.get_port()
    names = node_names(flying.server)
    assert NODES <= names
    n = len(flying.track.gates)
    assert n == 15
    for i in range(n):
        assert gizmo_name(i) in names
        assert {f"{gizmo_name(i)}/frame", f"{gizmo_name(i)}/arrow",
                f"{gizmo_name(i)}/label"} <= names
        handle = flying.server.scene._handle_from_node_name[gizmo_name(i)]
        assert isinstance(handle, viser.TransformControlsHandle)
        np.testing.assert_allclose(handle.position, flying.track.gates[i].position, atol=1e-6)
    assert not any(name.startswith(f"/gates/G{n}/") for name in names)
    spline = flying.scene.spline.points
    assert spline.shape == (SPLINE_SAMPLES - 1, 2, 3)
    np.testing.assert_allclose(spline, expected_spline(flying.track), atol=1e-4)
    deadline = time.monotonic() + 20.0  # the drone flies and streams (the rates are shown
    while flying.frames < 25 or flying.horizon_frames < 5:  # by bench_designer.py)
        assert time.monotonic() < deadline, (flying.frames, flying.horizon_frames)
        time.sleep(0.05)
    assert flying.scene.predicted.points.shape[0] >= 5
    start = np.array(flying.track.start.position)
    assert np.linalg.norm(flying.scene.drone.position - start) > 0.05


def test_a_gizmo_move_replans_and_changes_the_spline(designer: Designer) -> None:
    assert designer.scene is not None and designer.editor is not None
    before = designer.scene.spline.points.copy()
    gate = designer.track.gates[7]
    target = np.array(gate.position) + np.array([0.0, 1.0, 0.8])
    drag(designer, 7, target)
    assert designer.editor.wait_idle()
    snap = designer.editor.latest()
    # Within the limits (the default timing): the spline on the old durations at once, then
    # the re-timed plan with its check.
    assert snap.error is None and snap.version == 3
    assert snap.feasibility is not None
    np.testing.assert_allclose(snap.track.gates[7].position, target)
    after = designer.scene.spline.points
    assert np.abs(after - before).max() > 0.3
    np.testing.assert_allclose(after, expected_spline(snap.track), atol=1e-4)


def test_fifty_quick_moves_solve_far_fewer_times_and_end_on_the_last_pose(
        designer: Designer) -> None:
    assert designer.scene is not None and designer.editor is not None
    gate = designer.track.gates[5]
    yaw = np.linspace(0.0, 0.5, 50)
    poses = [(np.array(gate.position) + np.array([0.0, 0.04 * k, 0.02 * k]),
              np.array([np.cos(y / 2), 0.0, 0.0, np.sin(y / 2)])) for k, y in enumerate(yaw)]
    for pos, q in poses:
        drag(designer, 5, pos, q)
    assert designer.editor.wait_idle()
    assert designer.editor.posts == 50
    assert 1 <= designer.editor.solves <= 10, designer.editor.solves
    snap = designer.editor.latest()
    assert snap.error is None
    last = move_gate(designer.track, 5, *poses[-1])
    np.testing.assert_allclose(snap.track.gates[5].position, poses[-1][0])
    np.testing.assert_allclose(designer.scene.spline.points, expected_spline(last), atol=1e-4)


def test_a_failing_solve_keeps_the_last_spline_and_says_why(designer: Designer) -> None:
    assert designer.scene is not None and designer.editor is not None
    before = designer.scene.spline.points.copy()
    drag(designer, 3, np.array(designer.track.gates[4].position))  # onto its neighbour
    assert designer.editor.wait_idle()
    snap = designer.editor.latest()
    assert snap.error is not None and "coincide" in snap.error
    assert designer.errors and "coincide" in designer.errors[-1]
    assert "Re-plan failed" in designer._status.content
    np.testing.assert_array_equal(designer.scene.spline.points, before)
    assert snap.plan.track == designer.track  # the last good plan
    drag(designer, 3, np.array(designer.track.gates[3].position) + np.array([0.0, 0.0, 0.3]))
    assert designer.editor.wait_idle()
    assert designer.editor.latest().error is None
    assert np.abs(designer.scene.spline.points - before).max() > 1e-3


# --- the flight's switch -------------------------------------------------------------------

def _fly(track: Track, seconds: float) -> tuple[Plan, object, object]:
    spec = FlightSpec()
    v = get_vehicle(spec.vehicle)
    res = plan_trajectory(track, timing=TimingSpec(spec.speed_mps), limits=v.limits)
    plan = Plan(track, v, res.trajectory, spec)
    ctrl = build_controller(v, spec)
    sim = new_simulation(plan, log_flight=False, controller=ctrl)
    while sim.t < seconds:
        sim.step()
    return plan, ctrl, sim


def _replan(track: Track) -> Plan:
    spec = FlightSpec()
    v = get_vehicle(spec.vehicle)
    res = plan_trajectory(track, timing=TimingSpec(spec.speed_mps), limits=v.limits)
    return Plan(track, v, res.trajectory, spec)


@pytest.mark.parametrize("gate, shift", [(12, (0.0, 2.0, 1.0)), (3, (0.0, 1.5, 0.7))])
def test_the_reference_stays_continuous_across_a_switch(gate: int, shift: tuple) -> None:
    """A far gate (12) and the gate just ahead (3, the drone is past gate 1 at 6 s)."""
    track = default_track()
    _, ctrl, old = _fly(track, 6.0)
    moved = move_gate(track, gate, np.array(track.gates[gate].position) + shift,
                      np.array(track.gates[gate].quaternion_wxyz))
    plan = _replan(moved)
    new = new_simulation(plan, log_flight=False, controller=ctrl)
    retime(old, new)
    ref_old = old.reference_at(old.k)  # what the old flight would have used next
    ref_new = new.reference_at(new.k)
    jump = float(np.linalg.norm(ref_new.position_m - ref_old.position_m))
    print(f"gate {gate}: reference jump at the switch {jump * 100:.3f} cm, "
          f"t {old.t:.2f} -> {new.t:.2f} s")
    assert jump < 0.03
    # the re-timing itself (before the blend): the new trajectory's closest point
    t_new = closest_time(plan.trajectory, ref_old.position_m, 0.0, plan.trajectory.duration_s)
    residual = float(np.linalg.norm(plan.trajectory.evaluate(t_new) - ref_old.position_m))
    print(f"  closest point of the new trajectory {residual * 100:.2f} cm away")
    if gate == 12:  # far from the drone: the new trajectory passes where the old one was
        assert residual < 0.03
    nb = round(BLEND_S / ctrl.dt_s)  # after the blend: the new trajectory
    # (on the new trajectory's time, new.plan_time_s; new.t is the flight's clock, old.t)
    assert new.t == old.t
    np.testing.assert_allclose(new._ref[0][new.k + nb],
                               plan.trajectory.evaluate(new.plan_time_s + nb * ctrl.dt_s),
                               atol=0.05)
    assert np.linalg.norm(ref_new.velocity_mps - ref_old.velocity_mps) < 0.1
    assert new.referee.gates_passed == old.referee.gates_passed > 0
    np.testing.assert_array_equal(new.x, old.x)
    # no jump later either: consecutive reference points stay a speed's step apart
    p = new._ref[0][new.k:new.k + 40]
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert steps.max() < 20.0 * ctrl.dt_s
    for _ in range(40):  # and it flies on, following the reference
        new.step()
    assert not new.referee.crashed
    err = np.linalg.norm(new.x[:3] - new.reference_at(new.k).position_m)
    assert err < 1.0, err


def test_live_flight_retarget_without_the_thread() -> None:
    track = default_track()
    flight = LiveSession(track=track, run=False)
    for _ in range(80):
        flight.current().sim.step()
    old = flight.current().sim
    before = old.reference_at(old.k).position_m.copy()
    moved = move_gate(track, 10, np.array(track.gates[10].position) + np.array([0, 1.0, 0.5]),
                      np.array(track.gates[10].quaternion_wxyz))
    flight.retarget(_replan(moved))
    new = flight.current().sim
    assert new is not old and flight.retargets == 1
    assert np.linalg.norm(new.reference_at(new.k).position_m - before) < 0.03
    assert flight.latest() is not None and flight.latest().data["t"] == pytest.approx(new.t)


def test_move_to_spline_latency(designer: Designer) -> None:
    """Server side of a drag: the callback posts, the planner solves, the spline handle is
    assigned (the browser round trip is not included). Prints the median."""
    assert designer.scene is not None and designer.editor is not None
    gate = np.array(designer.track.gates[6].position)
    lat = []
    for k in range(20):
        version = designer.editor.latest().version
        t0 = time.perf_counter()
        drag(designer, 6, gate + np.array([0.0, 0.05 * (k + 1), 0.0]))
        while designer.editor.latest().version == version:
            time.sleep(0.0002)
        assert designer.editor.wait_idle()
        lat.append((time.perf_counter() - t0) * 1e3)
    print(f"move -> spline (15 gates): median {np.median(lat):.1f} ms, max {max(lat):.1f} ms")
    assert designer.editor.latest().error is None


def test_the_live_flight_follows_moves_and_stop_leaves_no_threads() -> None:
    baseline = {t.ident for t in threading.enumerate()}
    d = Designer(default_track(), port=0)
    d.start()
    try:
        assert set(designer_threads()) == set(DESIGNER_THREADS)
        time.sleep(0.5)
        assert d.flight is not None and d.editor is not None
        for k in range(10):
            drag(d, 9, np.array(d.track.gates[9].position) + np.array([0.0, 0.1 * k, 0.05 * k]))
            time.sleep(0.02)
        assert d.editor.wait_idle()
        deadline = time.monotonic() + 10.0
        while d.flight.current().plan.track != d.editor.latest().track:
            assert time.monotonic() < deadline, "the flight never switched"
            time.sleep(0.02)
        assert d.flight.retargets >= 2
        assert d.flight.stats()["t"] > 0.5 and not d.flight.current().failed
    finally:
        d.stop()
    d.stop()  # idempotent
    assert designer_threads() == []
    time.sleep(0.2)
    left = [t.name for t in threading.enumerate() if t.ident not in baseline and t.is_alive()]
    assert left == [], left


# --- as a browser: the websocket --------------------------------------------------------------

_frame_text = frame_payload
CAMERA = camera_message()


def test_a_browser_gizmo_update_over_the_websocket(designer: Designer) -> None:
    """Connect as the viser client does, send TransformControlsUpdateMessages; the planner
    re-solves, the spline changes, a failing move sends a notification. Prints the latency
    from the send to the new spline assigned on the server (median)."""
    import asyncio

    from websockets.asyncio.client import connect

    assert designer.scene is not None and designer.editor is not None
    editor, scene = designer.editor, designer.scene
    gate = np.array(designer.track.gates[6].position)
    q = [float(x) for x in designer.track.gates[6].quaternion_wxyz]

    def update(i: int, pos: np.ndarray) -> bytes:
        return gizmo_update(gizmo_name(i), pos, q)

    async def run() -> tuple[list[float], bytes]:
        url = f"ws://127.0.0.1:{designer.port}"
        async with connect(url, subprotocols=[f"viser-v{viser.__version__}"],
                           max_size=None) as ws:
            received: list[bytes] = []

            async def drain() -> None:
                async for raw in ws:
                    received.append(_frame_text(raw))

            task = asyncio.create_task(drain())
            await ws.send(CAMERA)  # the browser's first message: it counts as connected
            deadline = time.monotonic() + 5.0
            while not designer.server.get_clients():  # type: ignore[union-attr]
                assert time.monotonic() < deadline
                await asyncio.sleep(0.01)
            lat = []
            for k in range(15):
                before = scene.spline.points.copy()
                target = gate + np.array([0.0, 0.1 * (k + 1), 0.0])
                t0 = time.perf_counter()
                await ws.send(update(6, target))
                # this move's spline (not the previous move's re-timing, which may land now)
                while np.array_equal(scene.spline.points, before) or not np.allclose(
                        editor.latest().track.gates[6].position, target):
                    assert time.perf_counter() - t0 < 5.0, "no re-plan"
                    await asyncio.sleep(0.0005)
                lat.append((time.perf_counter() - t0) * 1e3)
            n = len(received)
            await ws.send(update(6, np.array(designer.track.gates[7].position)))  # fails
            while not any(b"NotificationShowMessage" in r for r in received[n:]):
                assert time.monotonic() < deadline + 10.0, "no notification"
                await asyncio.sleep(0.01)
            task.cancel()
            return lat, b"".join(received[n:])

    lat, after = asyncio.run(run())
    print(f"websocket move -> spline on the server (15 gates): median {np.median(lat):.1f} ms")
    assert b"NotificationShowMessage" in after and b"coincide" in after
    assert editor.latest().error is not None
    np.testing.assert_allclose(editor.latest().plan.track.gates[6].position,
                               gate + np.array([0.0, 1.5, 0.0]))


def test_put_live_switches_the_designer_and_its_flight(flying: Designer, tmp_path) -> None:
    """The REST API in the same process: PUT /live redraws the scene and restarts the flight
    on the stored track; a track the planner cannot solve changes nothing (422)."""
    from fastapi.testclient import TestClient

    from trackdesigner.io.formats.track_json import track_to_dict
    from trackdesigner.server.api.app import create_app
    from trackdesigner.server.api.settings import Settings
    from trackdesigner.server.api.store import TrackStore

    from ..core.helpers import curve_track

    assert flying.flight is not None and flying.scene is not None
    store = TrackStore(tmp_path / "tracks")
    flying.flight.store = store  # handed to the flight and the app alike (as serve does)
    app = create_app(Settings(data_dir=tmp_path / "d", live=False), live_session=flying.flight,
                     store=store)
    short = curve_track(5, radius=12.0, start=True, name="oval")
    with TestClient(app) as client:
        ident = client.post("/tracks", json=track_to_dict(short)).json()["id"]
        old_spline = np.array(flying.scene.spline.points).copy()
        r = client.put("/live", json={"track_id": ident, "controller": "mpc", "speed": 5.0})
        assert r.status_code == 200, r.text
        assert r.json()["track_name"] == "oval" and r.json()["track_id"] == ident
        assert flying.editor is not None and flying.editor.latest().track.name == "oval"
        names = node_names(flying.server)
        assert {gizmo_name(i) for i in range(5)} <= names and gizmo_name(5) not in names
        assert len(flying.scene.gizmos) == 5
        spline = np.array(flying.scene.spline.points)
        assert spline.shape == old_spline.shape and not np.allclose(spline, old_spline)
        ends = spline.reshape(-1, 3)
        for gate in short.gates:  # the new spline passes every gate of the oval
            assert np.min(np.linalg.norm(ends - gate.center, axis=1)) < 1.0
        # Consecutive coincident gates: the planner refuses; the design stays the oval.
        doc = track_to_dict(short)
        doc["gates"][2]["position"] = doc["gates"][1]["position"]
        bad = client.post("/tracks", json=doc).json()["id"]
        r = client.put("/live", json={"track_id": bad})
        assert r.status_code == 422 and "coincide" in r.text
        assert flying.editor.latest().track.name == "oval" and len(flying.scene.gizmos) == 5
        # Gizmo moves keep working on the new track.
        before = np.array(flying.scene.spline.points).copy()
        drag(flying, 2, np.array(short.gates[2].position) + np.array([0.0, 0.0, 1.0]))
        assert flying.editor.wait_idle()
        assert not np.allclose(np.array(flying.scene.spline.points), before)


def test_the_scene_draws_the_ground_obstacles_arena_and_waypoints() -> None:
    """A published indoor course (poles, the arena) and a waypoint task (spheres)."""
    from pathlib import Path

    from trackdesigner.io.files import load_track

    tracks = Path(__file__).resolve().parents[2] / "trackdesigner" / "data" / "tracks"
    lsy = load_track(tracks / "lsy_drone_racing_2025_26.json")
    d = Designer(lsy, port=0, fly=False)
    d.start()
    try:
        names = node_names(d.server)
        assert "/ground/plane" in names and "/arena" in names
        assert {f"/obstacles/{i}" for i in range(len(lsy.obstacles))} <= names
        assert f"{gizmo_name(0)}/frame/border" in names  # the frame's outer edge
        cpc = load_track(tracks / "uzh_split_s_cpc_waypoints.json")
        assert d.scene is not None
        d.scene.set_track(cpc)  # no obstacles, no arena: both go
        names = node_names(d.server)
        assert not any(n.startswith("/obstacles/") for n in names) and "/arena" not in names
        assert f"{gizmo_name(0)}/sphere" in names and f"{gizmo_name(0)}/arrow" not in names
    finally:
        d.stop()


def test_the_status_names_the_first_broken_rule_and_what_to_try() -> None:
    from pathlib import Path

    from trackdesigner.io.files import load_track

    tracks = Path(__file__).resolve().parents[2] / "trackdesigner" / "data" / "tracks"
    d = Designer(load_track(tracks / "lsy_drone_racing_2025_26.json"), port=0, fly=False)
    d.start()
    try:
        assert d.editor is not None and d.editor.wait_idle()
        snap = d.editor.latest()
        assert snap.feasibility is not None and not snap.feasibility.feasible
        text = d._status_text(snap)
        first = snap.feasibility.violations[0]
        assert f"First: {first.describe()}" in text and "Try " in text
    finally:
        d.stop()


def _small_track() -> Track:
    from trackdesigner.core.geometry.frames import quat_from_euler_zyx
    from trackdesigner.core.track.model import Gate, StartPose

    q = [tuple(quat_from_euler_zyx(np.radians(y), 0.0, 0.0)) for y in (90.0, 180.0)]
    return Track("two", (Gate((8.0, 0.0, 2.0), q[0], 1.5, 1.5),
                         Gate((8.0, 12.0, 2.0), q[1], 1.5, 1.5)),
                 start=StartPose((0.0, -2.0, 1.0), 0.0))


def test_the_race_line_is_planned_in_the_background_and_published() -> None:
    from trackdesigner.server.designer.editor import Editor

    published: list = []
    editor = Editor(_small_track(), FlightSpec(), on_plan=published.append)
    editor.start()
    try:
        before = editor.latest()
        progress: list[float] = []
        done = threading.Event()
        result: dict = {}

        def on_done(error: str | None, plan: Plan | None) -> None:
            result.update(error=error, plan=plan)
            done.set()

        assert editor.start_race(1, lambda f, m: progress.append(f), on_done)
        assert not editor.start_race(1, lambda f, m: None, on_done)  # one at a time
        assert done.wait(120.0) and result["error"] is None
        assert editor.wait_idle(10.0)
        snap = editor.latest()
        assert snap.version > before.version and snap.plan.race is not None
        assert snap.spec == before.spec  # the panel's timing stays for the next change
        assert snap.plan.trajectory.gate_times_s[-1] < before.plan.trajectory.gate_times_s[-1]
        assert progress and all(0.0 <= f <= 1.0 for f in progress)
        assert published and published[-1] is snap
        # The next change is planned the panel's way (within the limits) again.
        editor.post_move(0, np.array([8.0, 0.5, 2.0]),
                         np.array(before.track.gates[0].quaternion_wxyz))
        assert editor.wait_idle(30.0)
        assert editor.latest().plan.race is None
    finally:
        editor.stop()


def test_a_race_line_is_dropped_when_cancelled_or_when_the_track_changes() -> None:
    from trackdesigner.server.designer.editor import Editor

    editor = Editor(_small_track(), FlightSpec())
    editor.start()
    try:
        for how in ("cancel", "edit"):
            done, started = threading.Event(), threading.Event()
            result: dict = {}

            def on_done(error: str | None, plan: Plan | None, done: threading.Event = done,
                        result: dict = result) -> None:
                result.update(error=error, plan=plan)
                done.set()

            assert editor.start_race(3, lambda f, m, ev=started: ev.set(), on_done)
            assert started.wait(60.0)
            version = editor.latest().version
            if how == "cancel":
                editor.cancel_race()
            else:
                editor.post_move(1, np.array([8.0, 12.5, 2.0]),
                                 np.array(editor.latest().track.gates[1].quaternion_wxyz))
            assert done.wait(60.0)
            assert result["plan"] is None
            assert result["error"] == ("cancelled" if how == "cancel"
                                       else "the track changed while the race line was planned")
            assert editor.wait_idle(30.0)
            assert editor.latest().plan.race is None
            assert editor.latest().version >= version
    finally:
        editor.stop()
