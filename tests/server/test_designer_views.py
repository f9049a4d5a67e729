"""What the designer shows, after an hour of use (issue 15): the first view and the markers
follow the track's size, the selected gate alone has handles (each browser its own), the
ground is a surface, the MPC's horizon goes with the LQR, a user's speed-up pick sticks, the
flown path is drawn coloured by its error, warnings and panel ranges are right."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from trackdesigner.core.control.mpc import MAX_HORIZON_STEPS
from trackdesigner.core.track.model import Gate, Track
from trackdesigner.io.builtin import default_track
from trackdesigner.io.files import load_track
from trackdesigner.server.designer import Designer, gizmo_name
from trackdesigner.server.designer.app import track_points
from trackdesigner.server.designer.scene import (
    PANEL_FRACTION,
    VIEW_ASPECT,
    VIEW_FILL,
    SceneScale,
    error_colours,
    frame_view,
)

from .browsers import Browser
from .test_designer_panel import settle, wait_for

TRACKS = "trackdesigner/data/tracks"
FOV = 1.309  # viser's initial vertical field of view, rad


def window(position: np.ndarray, look_at: np.ndarray, points: np.ndarray, fov: float = FOV,
           aspect: float = VIEW_ASPECT) -> tuple[np.ndarray, np.ndarray]:
    """Window coordinates (u right, v up; -1..1) of world points for a camera."""
    f = (look_at - position) / np.linalg.norm(look_at - position)
    right = np.cross(f, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    rel = points - position
    z = rel @ f
    assert np.all(z > 0)
    tv = np.tan(fov / 2.0)
    return (rel @ right) / (z * tv * aspect), (rel @ up) / (z * tv)


@pytest.mark.parametrize("name", ["builtin", "lsy_drone_racing_2025_26.json",
                                  "uzh_split_s_togt_gates.json", "iros2022_safe_control_gym.json"])
def test_the_first_view_shows_every_gate_left_of_the_panel_and_fills_it(name: str) -> None:
    track = default_track() if name == "builtin" else load_track(f"{TRACKS}/{name}")
    pts = track_points(track)
    position, look_at = frame_view(pts, FOV)
    u, v = window(position, look_at, pts)
    free_right = 1.0 - 2.0 * PANEL_FRACTION  # the panel covers the window's right part
    assert u.min() >= -1.0 and u.max() <= free_right + 1e-9 and np.abs(v).max() <= 1.0
    # filled: the picture spans nearly all the free width or height
    assert (u.max() - u.min()) > 0.95 * VIEW_FILL * (1.0 + free_right) or \
        (v.max() - v.min()) > 0.95 * VIEW_FILL * 2.0, (u.min(), u.max(), v.min(), v.max())


def test_markers_are_sized_from_the_gates() -> None:
    """The lsy course (0.4 m gates, 2.5 m across) against the built-in one (1.5 m, 110 m)."""
    small = SceneScale.of(load_track(f"{TRACKS}/lsy_drone_racing_2025_26.json"))
    big = SceneScale.of(default_track())
    assert small.gate_m == pytest.approx(0.4) and big.gate_m == pytest.approx(1.5)
    assert small.arrow_m == pytest.approx(0.4) and big.arrow_m == pytest.approx(1.5)
    assert small.start_axes_m < 0.2 < big.start_axes_m
    assert small.cell_m == pytest.approx(0.1) and big.cell_m == pytest.approx(10.0)
    assert small.drone < big.drone == 1.0


def test_only_the_selected_gate_has_handles_each_browser_its_own(designer: Designer) -> None:
    d = designer
    assert d.scene is not None
    for g in d.scene.gizmos:  # the shared gizmos: no handles at all
        assert g.disable_axes and g.disable_rotations and g.disable_sliders
    with Browser(d) as a, Browser(d) as b:
        b.view.select(4)
        own_a = d.scene._selected[a.client_id].gizmo
        own_b = d.scene._selected[b.client_id].gizmo
        assert own_a.name == gizmo_name(0) and own_b.name == gizmo_name(4)
        for own in (own_a, own_b):  # translate and rotate, a constant size on screen
            assert not own.disable_axes and not own.disable_rotations and own.fixed
        np.testing.assert_allclose(own_b.position, d.track.gates[4].position)


def test_the_ground_is_an_opaque_surface_under_the_gates(designer: Designer) -> None:
    d = designer
    assert d.scene is not None
    plane = d.server.scene._handle_from_node_name["/ground/plane"]
    assert plane.opacity is None  # opaque: a path below it is hidden from above
    lo, hi = d.track.bounds(0.0)
    w, h, thick = plane.dimensions
    assert w >= hi[0] - lo[0] and h >= hi[1] - lo[1] and plane.position[2] < 0.0
    top = plane.position[2] + thick / 2
    assert -0.01 * d.scene.scale.cell_m < top < 0.0  # just below the grid (10 m cells here)


def test_the_mpc_horizon_is_hidden_without_a_prediction(designer: Designer) -> None:
    d = designer
    assert d.scene is not None
    d.scene.set_horizons(np.zeros((5, 3)) + np.arange(5)[:, None], np.ones((5, 3)))
    assert d.scene.predicted.visible and d.scene.reference.visible
    d.scene.set_horizons(np.zeros((0, 3)), np.zeros((0, 3)))  # the LQR's stream
    assert not d.scene.predicted.visible and not d.scene.reference.visible
    d.scene.set_horizons(np.zeros((5, 3)) + np.arange(5)[:, None], np.ones((5, 3)))
    assert d.scene.predicted.visible


def test_a_users_speed_up_is_not_undone_by_an_older_snapshot(flying: Designer) -> None:
    """The render thread shows the flight's speed-up every 100 ms; a snapshot taken before
    the user's pick still says 1x and must not put the dropdown back."""
    d = flying
    p = d.panel
    assert p is not None and d.flight is not None
    assert wait_for(lambda: d.flight.latest() is not None)
    stale = dict(d.flight.latest().data, time_scale=1.0)
    p.update_live(stale)
    p.time_scale.value = "4x"  # the user's pick (fires the callback)
    assert d.flight.time_scale == 4.0
    p.update_live(stale)  # what the render thread had in hand
    assert p.time_scale.value == "4x"
    p.update_live(dict(stale, time_scale=0.5))  # the REST API changes it: shown
    assert p.time_scale.value == "0.5x"


def test_the_flown_path_is_drawn_coloured_by_the_error(flying: Designer) -> None:
    d = flying
    assert d.panel is not None and d.scene is not None
    d.panel.show_flown.value = True
    assert d.scene.flown_shown
    assert wait_for(lambda: len(d._path) > 20, 30.0)
    assert wait_for(lambda: np.asarray(d.scene.flown.points).shape[0] > 1, 10.0)
    pts = np.asarray(d.scene.flown.points)
    flown = np.array([p for _, p, _ in d._path])  # the lap so far (no lap complete yet)
    assert np.linalg.norm(pts[0, 0] - flown[0]) < 1e-5  # from the lap's start ... (float32)
    assert np.linalg.norm(flown - pts[-1, 1], axis=1).min() < 1e-5  # ... along what was flown
    assert np.ptp(pts.reshape(-1, 3), axis=0).max() > 1.0  # metres of it
    d.panel.show_flown.value = False
    assert not d.scene.flown_shown
    low, high = error_colours(np.array([0.0, 1.0]))
    assert not np.array_equal(low, high)


def test_a_gate_frame_in_the_ground_is_a_warning_in_the_status(designer: Designer) -> None:
    d = designer
    track = Track(name="low", gates=(Gate(position=(0.0, 0.0, 0.5), name="G1"),
                                     Gate(position=(10.0, 0.0, 2.0), name="G2"),
                                     Gate(position=(20.0, 5.0, 2.0), name="G3")))
    d.open_track(track)
    settle(d)
    assert "Warning: the frame of G1 reaches" in d._status.content
    d.open_track(dataclasses.replace(track, gates=(
        dataclasses.replace(track.gates[0], position=(0.0, 0.0, 2.0)), *track.gates[1:])))
    settle(d)
    assert "Warning" not in d._status.content


def test_panel_ranges_decimals_and_folds(designer: Designer) -> None:
    d = designer
    p = d.panel
    assert p is not None
    assert p.mpc_horizon.max == MAX_HORIZON_STEPS  # what MPCConfig accepts, no less
    p.mpc_horizon.value = 150
    settle(d)
    assert d.editor.spec.mpc_horizon == 150
    gui = d.server.gui
    folders = {h.label: h for h in gui._container_handle_from_uuid.values()
               if hasattr(h, "label")}
    for folded in ("Flight", "Timing & planner", "Race line", "Track"):
        assert folders[folded].expand_by_default is False, folded
    assert folders["Live"].expand_by_default is True
    gate = dataclasses.replace(d.track.gates[2])
    d.open_track(dataclasses.replace(d.track, gates=(
        *d.track.gates[:2],
        dataclasses.replace(gate, quaternion_wxyz=(0.9238795, 0.0, 0.0, 0.3826834)),
        *d.track.gates[3:])))
    with Browser(d) as b:
        b.view.select(2)
        angles = b.view.gate_angles.value
        assert all(round(a, 1) == a for a in angles), angles  # one decimal each


def test_new_colours_come_as_a_new_line_never_an_in_place_update(designer: Designer) -> None:
    """viser 1.1's browser client draws a line grey when its colours change in place or a
    same-named line replaces it: the spline's new colours (colour by speed) are a new line
    under a new name, the old one removed; a points-only change keeps the line."""
    d = designer
    assert d.scene is not None and d.panel is not None
    scene = d.server.scene._handle_from_node_name
    first = d.scene.spline
    d.panel.by_speed.value = True
    second = d.scene.spline
    assert second.name != first.name and second.name.startswith("/spline/")
    assert first.name not in scene and second.name in scene
    assert not np.array_equal(np.asarray(second.colors), np.asarray(first.colors))
    snap = d.editor.latest()
    d.scene.set_spline(snap.plan.trajectory, snap.feasibility)  # the same colours again
    assert d.scene.spline is second
