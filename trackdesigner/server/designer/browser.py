"""What each browser has for itself: its selected gate (with its own gizmo handles), the
*Selected gate* controls, and its *View* (follow the drone, screenshot).

The track and the flight are shared by every browser (:mod:`.panel`); the selection, the
chase camera and the panel's folding are one browser's own, so one user never moves another's
camera or selection. A :class:`BrowserView` is built for each browser when it connects (on
viser's ``client.gui``) and dropped when it leaves; a browser that reloads or reconnects is a
new client and gets a new one (gate 1 selected).

Threading: as in :mod:`.panel`, the callbacks run on viser's thread pool and only post
commands; :meth:`BrowserView.sync` runs on the planner thread.
"""

from __future__ import annotations

import io
import logging
import threading
import time

import numpy as np
import viser

from trackdesigner.core.track import edits
from trackdesigner.core.track.model import Track
from trackdesigner.server.designer.editor import DesignSnapshot, Editor
from trackdesigner.server.designer.panel import Notify, Synced, gate_label
from trackdesigner.server.designer.scene import DesignerScene

log = logging.getLogger(__name__)

SCREENSHOT_PX = (1080, 1920)  # height, width of an exported view
SCREENSHOT_TIMEOUT_S = 20.0
ANGLE_DECIMALS = 1  # yaw / pitch / roll shown to 0.1 degree
POSITION_DECIMALS = 3  # millimetres


def gate_options(track: Track) -> tuple[str, ...]:
    """The gate dropdown's entries, in course order."""
    return tuple(gate_label(i, g.name) for i, g in enumerate(track.gates))


def png_bytes(image: np.ndarray) -> bytes:
    """An (H, W, 3|4) uint8 image as PNG."""
    import matplotlib.image

    buf = io.BytesIO()
    matplotlib.image.imsave(buf, np.ascontiguousarray(image), format="png")
    return buf.getvalue()


class BrowserView(Synced):
    """One browser's own controls and selection.

    ``on_select(client_id, i)`` is called after the user picks gate ``i`` (the designer moves
    this browser's gizmo handles to it).
    """

    def __init__(self, client: viser.ClientHandle, editor: Editor, scene: DesignerScene,
                 notify: Notify, *, order: float = 3.0) -> None:
        super().__init__()
        self.client, self.editor, self.scene = client, editor, scene
        self.notify = notify
        self._lock = threading.Lock()
        self.selected = 0
        self.chase: tuple[np.ndarray, np.ndarray] | None = None  # (eye, target), smoothed
        self.chase_heading = np.array([1.0, 0.0, 0.0])
        gui = client.gui
        track = editor.latest().track
        with gui.add_folder("View", order=0.5):
            self.follow = gui.add_checkbox(
                "Follow the drone", False,
                hint="A chase camera behind the drone, in this browser only (off: free)")
            self.screenshot = gui.add_button(
                "Save view as PNG", icon=viser.Icon.CAMERA,
                hint=f"This browser's current view, {SCREENSHOT_PX[1]}x{SCREENSHOT_PX[0]} px")
        with gui.add_folder("Selected gate", order=order):
            options = gate_options(track)
            self.gate = gui.add_dropdown("Gate", options, initial_value=options[0],
                                         hint="Or click a gate's opening in the scene")
            self.order_buttons = gui.add_button_group(
                "Edit", ("Add after", "Delete", "Up", "Down"))
            self.gate_name = gui.add_text("Gate name", track.gates[0].name or "",
                                          hint="The selected gate's name (its label)")
            self.gate_position = gui.add_vector3("Position (m)", track.gates[0].position,
                                                 step=0.1)
            self.gate_angles = gui.add_vector3("Yaw / pitch / roll (°)",
                                               track.gates[0].yaw_pitch_roll_deg, step=0.1)
            self.gate_size = gui.add_vector2(
                "Width / height (m)", (track.gates[0].width_m, track.gates[0].height_m),
                min=(0.05, 0.05), step=0.05)
        self.screenshot.on_click(self._on_screenshot)
        self.gate.on_update(self._on_gate_selected)
        self.order_buttons.on_click(self._on_order)
        for h in (self.gate_name, self.gate_position, self.gate_angles, self.gate_size):
            h.on_update(self._on_gate_fields)
        self.scene.select(client, 0)
        self.sync(editor.latest())

    @property
    def client_id(self) -> int:
        return self.client.client_id

    # -- shown from the design (planner thread) --

    def sync(self, snap: DesignSnapshot) -> None:
        """Show ``snap``'s gates: the dropdown and the selected gate's fields."""
        track = snap.track
        options = gate_options(track)
        with self._lock:
            self.selected = min(self.selected, len(track.gates) - 1)
            selected = self.selected
        if tuple(self.gate.options) != options:
            self._set(self.gate, "options", options)
        self._set(self.gate, "value", options[selected])
        self._show_gate(track, selected)
        if self.scene.selected(self.client_id) != selected:  # e.g. a gate added after it
            self.scene.select(self.client, selected)

    def _show_gate(self, track: Track, i: int) -> None:
        g = track.gates[i]
        s = self._set
        s(self.gate_name, "value", g.name or "")
        s(self.gate_position, "value", tuple(round(x, POSITION_DECIMALS) for x in g.position))
        s(self.gate_angles, "value",
          tuple(round(a, ANGLE_DECIMALS) + 0.0 for a in g.yaw_pitch_roll_deg))
        s(self.gate_size, "value", (g.width_m, g.height_m))

    def select(self, i: int) -> None:
        """Select gate ``i`` in this browser (a click on its opening, a drag, the dropdown):
        the fields show it and this browser's handles move to it."""
        track = self.editor.latest().track
        if not 0 <= i < len(track.gates):
            return
        with self._lock:
            changed, self.selected = self.selected != i, i
        if changed or self.scene.selected(self.client_id) != i:
            self._set(self.gate, "value", gate_options(track)[i])
            self._show_gate(track, i)
            self.scene.select(self.client, i)

    # -- the user's changes (viser's thread pool) --

    def _on_gate_selected(self, event: viser.GuiEvent) -> None:
        if self._syncing:
            return
        options = tuple(self.gate.options)
        if self.gate.value in options:
            self.select(options.index(self.gate.value))

    def _on_order(self, event: viser.GuiEvent) -> None:
        with self._lock:
            i = self.selected
        action = self.order_buttons.value
        if action == "Add after":
            self.editor.post_edit(f"add a gate after gate {i + 1}",
                                  lambda t: edits.add_gate_after(t, i))
            new_selected = i + 1
        elif action == "Delete":
            self.editor.post_edit(f"delete gate {i + 1}", lambda t: edits.delete_gate(t, i))
            new_selected = max(i - 1, 0)
        else:
            delta = -1 if action == "Up" else 1
            self.editor.post_edit(f"move gate {i + 1} {action.lower()}",
                                  lambda t: edits.move_gate_in_order(t, i, delta))
            new_selected = i + delta
        with self._lock:
            self.selected = max(new_selected, 0)

    def _on_gate_fields(self, event: viser.GuiEvent) -> None:
        if self._syncing:
            return
        with self._lock:
            i = self.selected
        name = self.gate_name.value.strip() or None
        position = tuple(float(x) for x in self.gate_position.value)
        angles = tuple(float(x) for x in self.gate_angles.value)
        width, height = (float(x) for x in self.gate_size.value)

        def edit(track: Track) -> Track:
            return edits.set_gate(track, i, position=position,
                                  yaw_pitch_roll_deg=angles,
                                  width_m=width, height_m=height, name=name)

        self.editor.post_edit(f"gate {i + 1}", edit)

    def _on_screenshot(self, event: viser.GuiEvent) -> None:
        """Render this browser's view and send it back as a PNG download."""
        self.screenshot.disabled = True
        try:
            height, width = SCREENSHOT_PX
            image = self.client.get_render(height, width, transport_format="png",
                                           timeout=SCREENSHOT_TIMEOUT_S)
            name = f"trackdesigner-{time.strftime('%Y%m%d-%H%M%S')}.png"
            self.client.send_file_download(name, png_bytes(image), save_immediately=True)
        except Exception as exc:  # no answer from the browser in time, a closed tab
            log.debug("screenshot failed", exc_info=True)
            self.notify(self.client, "Screenshot failed", str(exc) or type(exc).__name__, True)
        finally:
            self.screenshot.disabled = False

