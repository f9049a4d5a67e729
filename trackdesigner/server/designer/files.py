"""The designer's "Files" panel: open track files, save/export the design, the server store.

:class:`FilesPanel` puts the buttons into a viser GUI; what it reads and sends is in
:mod:`trackdesigner.server.designer.transfers` (uploads through the one track reader, the
FlightGoggles pairing, downloads byte-identical to the CLI's files). Its callbacks run on viser's
thread pool; nothing escapes them (every failure becomes an error notification). The callback
bodies are plain methods taking the client, for tests and for the designer.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import viser

from trackdesigner.core.errors import TrackDesignerError
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.track.model import Track
from trackdesigner.io.files import track_bytes, trajectory_bytes
from trackdesigner.io.reader import DEFAULT_GATE_LIBRARY, TRACK_SUFFIXES, file_label
from trackdesigner.server.api.errors import NotFound
from trackdesigner.server.api.store import Store
from trackdesigner.server.designer.transfers import (
    CRAZYFLIE_CSV,
    TRAJECTORY_JSON,
    FlightGogglesPair,
    GateLibrary,
    PendingChallenge,
    download_name,
)

__all__ = ["FilesPanel"]

log = logging.getLogger(__name__)

# The file picker's filter (the HTML accept attribute): the suffixes the importer reads
ACCEPT = ",".join(TRACK_SUFFIXES)
MAX_LABEL_NAME_CHARS = 40  # of a track name in the store dropdown
SHORT_ID_CHARS = 8

Notify = Callable[[viser.ClientHandle | None, str, str, bool], None]


# --- the panel ---------------------------------------------------------------------------------

NO_STORE_HINT = ("No track store: run the designer with the REST API (trackdesigner serve) to "
                 "save tracks on the server")
SAVE_HINT = ("Store the track on the server (the first save creates it, later saves replace it "
             "under the same id)")
OPEN_HINT = "Replace the design by the selected stored track"
LIST_HINT = "The tracks in the server's store"
NO_TRACKS = "(no stored tracks)"
NO_STORE = "(no track store)"


def _short(ident: str) -> str:
    return ident[:SHORT_ID_CHARS]


class FilesPanel:
    """The "Files" folder of the designer's control panel.

    Args:
        gui: Where to add the folder.
        current: The design now: (track, last good trajectory).
        open_track: Replace the design (2nd argument: its store id, or None); raises
            ``TrackDesignerError`` if planning fails (then nothing changes).
        store: The server's track store (None: no REST API attached; re-checked on every use).
        notify: ``(client, title, message, is_error)``.
        order: The folder's place in the panel.
    """

    def __init__(self, gui: viser.GuiApi, *,
                 current: Callable[[], tuple[Track, Trajectory]],
                 open_track: Callable[[Track, str | None], None],
                 store: Callable[[], Store | None],
                 notify: Notify,
                 order: float | None = None) -> None:
        self._current, self._open_track = current, open_track
        self._store, self._notify = store, notify
        self._lock = threading.RLock()  # our own state: the store id, the dropdown's labels
        self._save_lock = threading.Lock()  # one save at a time: the first one creates once
        self._store_id: str | None = None
        self._labels: dict[str, str] = {}  # dropdown label -> store id
        self.flightgoggles = FlightGogglesPair()

        self.folder = gui.add_folder("Files", order=order)
        with self.folder:
            self.open_button = gui.add_upload_button(
                "Open file", icon=viser.Icon.FOLDER_OPEN, mime_type=ACCEPT,
                hint="A track: track@1 (.json), lsy_drone_racing level (.toml) or FlightGoggles "
                     "(.yaml/.yml: the challenge and its gate library "
                     f"{DEFAULT_GATE_LIBRARY}, one after the other, in either order)")
            self.save_button = gui.add_button(
                "Save track (JSON)", icon=viser.Icon.DEVICE_FLOPPY,
                hint="Download the track as trackdesigner/track@1 JSON")
            self.export_json_button = gui.add_button(
                "Export trajectory (JSON)", icon=viser.Icon.DOWNLOAD,
                hint="Download the last good trajectory as trackdesigner/trajectory@1 JSON")
            self.export_csv_button = gui.add_button(
                "Export trajectory (Crazyflie CSV)", icon=viser.Icon.DOWNLOAD,
                hint="Download the last good trajectory as Crazyflie poly4d CSV (degree <= 7)")
            self.store_folder = gui.add_folder("Server store")
        with self.store_folder:
            self.store_status = gui.add_markdown("")
            self.store_save_button = gui.add_button("Save to server",
                                                    icon=viser.Icon.CLOUD_UPLOAD, hint=SAVE_HINT)
            self.store_dropdown = gui.add_dropdown("Stored tracks", (NO_TRACKS,), hint=LIST_HINT)
            self.store_refresh_button = gui.add_button(
                "Refresh list", icon=viser.Icon.REFRESH, hint="Re-read the server's store")
            self.store_open_button = gui.add_button("Open from server",
                                                    icon=viser.Icon.CLOUD_DOWNLOAD, hint=OPEN_HINT)

        self.open_button.on_upload(self._guard(self._on_upload))
        self.save_button.on_click(self._guard(lambda e: self.download_track(e.client)))
        self.export_json_button.on_click(
            self._guard(lambda e: self.export_trajectory_json(e.client)))
        self.export_csv_button.on_click(
            self._guard(lambda e: self.export_crazyflie_csv(e.client)))
        self.store_save_button.on_click(self._guard(lambda e: self.save_to_store(e.client)))
        self.store_refresh_button.on_click(self._guard(lambda e: self._refresh_clicked(e.client)))
        self.store_open_button.on_click(self._guard(lambda e: self.open_from_store(e.client)))
        self.refresh_store()

    # -- state ----------------------------------------------------------------------------------

    @property
    def store_id(self) -> str | None:
        """The store id the design is saved under (None: not saved, or changed since opened)."""
        with self._lock:
            return self._store_id

    def set_store_id(self, ident: str | None) -> None:
        """Remember (or, with None, forget) the store id of the design, e.g. when the design is
        replaced outside this panel."""
        available = self._store() is not None
        with self._lock:
            self._store_id = ident
            self._show_status(available)

    def _show_status(self, available: bool) -> None:
        """The markdown line (call with the lock held)."""
        if not available:
            text = "*Server store: not available (no REST API attached).*"
        elif self._store_id is None:
            text = "Not saved on the server yet."
        else:
            text = f"Saved on the server as `{self._store_id}`."
        self.store_status.content = text

    # -- the callbacks ----------------------------------------------------------------------

    def _guard(self, body: Callable[[Any], object]) -> Callable[[Any], None]:
        """A viser callback running ``body(event)``; nothing escapes it."""
        def callback(event: Any) -> None:
            client = getattr(event, "client", None)
            try:
                body(event)
            except Exception as exc:  # a bug: report it rather than lose it in the pool
                log.exception("designer files panel: callback failed")
                self._tell(client, "Internal error", f"{type(exc).__name__}: {exc}", True)
        return callback

    def _tell(self, client: viser.ClientHandle | None, title: str, message: str,
              is_error: bool) -> None:
        try:
            self._notify(client, title, message, is_error)
        except Exception:  # a client that just left
            log.debug("notification %r failed", title, exc_info=True)

    def _on_upload(self, event: Any) -> None:
        uploaded = event.target.value
        self.upload(event.client, uploaded.name, uploaded.content)

    def _send(self, client: viser.ClientHandle | None, filename: str, data: bytes) -> None:
        if client is None:
            log.debug("download %s without a client: not sent", filename)
            return
        client.send_file_download(filename, data, save_immediately=True)

    def _design(self, client: viser.ClientHandle | None, title: str
                ) -> tuple[Track, Trajectory] | None:
        try:
            return self._current()
        except TrackDesignerError as exc:
            self._tell(client, title, str(exc), True)
            return None

    # -- files ----------------------------------------------------------------------------------

    def upload(self, client: viser.ClientHandle | None, filename: str, content: bytes
               ) -> Track | GateLibrary | PendingChallenge | None:
        """Open an uploaded file (a FlightGoggles half is remembered); what it was, or None
        when it failed (notified; the design and the store id are unchanged)."""
        shown = file_label(filename)
        try:
            result = self.flightgoggles.feed(filename, content)
        except TrackDesignerError as exc:
            self._tell(client, f"Cannot open {shown}", str(exc), True)
            return None
        if isinstance(result, GateLibrary):
            self._tell(client, f"Gate library {shown} loaded",
                       "Now open the FlightGoggles challenge (.yaml with gate_names).", False)
            return result
        if isinstance(result, PendingChallenge):
            self._tell(client, f"{shown} needs its gate library",
                       f"Now open the gate library of this challenge ({DEFAULT_GATE_LIBRARY}).",
                       False)
            return result
        if not self._open(client, result, None, shown):
            return None
        return result

    def _open(self, client: viser.ClientHandle | None, track: Track, ident: str | None,
              shown: str) -> bool:
        """``open_track`` and, if it worked, remember ``ident``; False (notified) if not."""
        try:
            self._open_track(track, ident)
        except TrackDesignerError as exc:
            self._tell(client, f"Cannot open {shown}",
                       f"planning {track.name!r} failed: {exc}. The design is unchanged.", True)
            return False
        self.set_store_id(ident)
        laps = f", {track.laps} laps" if track.laps > 1 else ""
        self._tell(client, f"Opened {track.name}", f"{len(track.gates)} gates{laps}"
                   + (f" (server id {_short(ident)})" if ident else ""), False)
        return True

    def download_track(self, client: viser.ClientHandle | None) -> None:
        """Send the track as track@1 JSON to ``client``."""
        design = self._design(client, "Cannot save the track")
        if design is not None:
            track = design[0]
            self._send(client, download_name(track.name, ".json"), track_bytes(track))

    def export_trajectory_json(self, client: viser.ClientHandle | None) -> None:
        """Send the last good trajectory as trajectory@1 JSON to ``client``."""
        self._export(client, "Cannot export the trajectory", TRAJECTORY_JSON)

    def export_crazyflie_csv(self, client: viser.ClientHandle | None) -> None:
        """Send the last good trajectory as Crazyflie CSV to ``client`` (degree <= 7)."""
        self._export(client, "Cannot export the Crazyflie CSV", CRAZYFLIE_CSV)

    def _export(self, client: viser.ClientHandle | None, title: str,
                kind: tuple[str, str]) -> None:
        """Send the trajectory; ``kind``: (the download's suffix, the file format's suffix)."""
        design = self._design(client, title)
        if design is None:
            return
        track, traj = design
        download, fmt = kind
        try:
            data = trajectory_bytes(traj, fmt)
        except TrackDesignerError as exc:
            self._tell(client, title, str(exc), True)
            return
        self._send(client, download_name(track.name, download), data)

    # -- the server store -----------------------------------------------------------------------

    def _require_store(self, client: viser.ClientHandle | None, title: str
                       ) -> Store | None:
        store = self._store()
        if store is None:
            self._sync_enabled(None)
            self._tell(client, title, NO_STORE_HINT, True)
        return store

    def _sync_enabled(self, store: Store | None) -> None:
        """Server buttons on only with a store (the open button also needs a stored track)."""
        with self._lock:
            hint = NO_STORE_HINT if store is None else None
            for widget, default in ((self.store_save_button, SAVE_HINT),
                                    (self.store_open_button, OPEN_HINT),
                                    (self.store_dropdown, LIST_HINT)):
                widget.disabled = store is None
                widget.hint = hint or default
            if store is not None and not self._labels:
                self.store_open_button.disabled = True
            self._show_status(store is not None)

    def _refresh_clicked(self, client: viser.ClientHandle | None) -> None:
        if self._require_store(client, "Cannot list the stored tracks") is not None:
            self.refresh_store()

    def refresh_store(self, select: str | None = None) -> None:
        """Re-read the store's list into the dropdown (keeping the selection, or selecting
        ``select``) and enable or disable the server buttons."""
        store = self._store()
        items = store.list() if store is not None else []
        with self._lock:
            previous = self._labels.get(self.store_dropdown.value)
            labels: dict[str, str] = {}
            for item in items:
                ident, name = item["id"], str(item["name"])
                if len(name) > MAX_LABEL_NAME_CHARS:
                    name = name[: MAX_LABEL_NAME_CHARS - 1] + "…"
                label = f"{name} — {_short(ident)}"
                if label in labels:
                    label = f"{name} — {ident}"
                labels[label] = ident
            self._labels = labels
            want = select or previous
            if labels:
                self.store_dropdown.options = tuple(labels)
                chosen = next((lb for lb, i in labels.items() if i == want), None)
                if chosen is not None:
                    self.store_dropdown.value = chosen  # type: ignore[misc]  # viser: setter unseen
            else:
                self.store_dropdown.options = (NO_TRACKS if store is not None else NO_STORE,)
            self._sync_enabled(store)

    def selected_id(self) -> str | None:
        """The store id selected in the dropdown (None: the store is empty)."""
        with self._lock:
            return self._labels.get(self.store_dropdown.value)

    def save_to_store(self, client: viser.ClientHandle | None) -> str | None:
        """Store the design: create on the first save, then replace under the same id (a
        track deleted from the store meanwhile is created anew); the id, or None (notified)."""
        title = "Cannot save to the server"
        store = self._require_store(client, title)
        if store is None:
            return None
        design = self._design(client, title)
        if design is None:
            return None
        track = design[0]
        again = ""
        try:
            with self._save_lock:
                ident = self.store_id
                if ident is not None:
                    try:
                        store.put(ident, track)
                    except NotFound:
                        again = f" (the stored track {_short(ident)} was deleted: saved anew)"
                        ident = None
                if ident is None:
                    ident = store.create(track)
                self.set_store_id(ident)
        except (OSError, TrackDesignerError) as exc:
            self._tell(client, title, f"{type(exc).__name__}: {exc}", True)
            return None
        self.refresh_store(select=ident)
        self._tell(client, f"Saved {track.name} on the server", f"id {ident}{again}", False)
        return ident

    def open_from_store(self, client: viser.ClientHandle | None, ident: str | None = None
                        ) -> bool:
        """Replace the design by the stored track ``ident`` (default: the one selected in the
        dropdown) and remember its id; False (notified) if that failed."""
        title = "Cannot open from the server"
        store = self._require_store(client, title)
        if store is None:
            return False
        if ident is None:
            ident = self.selected_id()
            if ident is None:
                self._tell(client, title, "no stored track selected (the store is empty)",
                           True)
                return False
        try:
            track = store.get(ident)
        except NotFound as exc:
            self._tell(client, title, f"{exc} (deleted meanwhile?)", True)
            self.refresh_store()
            return False
        return self._open(client, track, ident, f"{track.name} ({_short(ident)})")
