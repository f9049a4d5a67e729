"""The designer's "Files" panel: open track files, save/export the design, the server store.

Pure helpers (no browser needed):

* :func:`import_upload` reads one uploaded file by its suffix: ``.json`` (track@1), ``.toml``
  (lsy_drone_racing level), ``.yaml``/``.yml`` (FlightGoggles). FlightGoggles needs two
  files, and a browser uploads one at a time: a YAML mapping without ``gate_names`` whose
  entries hold ``nominal_location`` is a gate library (returned as :class:`GateLibrary`); a
  challenge without a library raises :class:`NeedsGateLibrary`. :class:`FlightGogglesPair`
  remembers whichever half came first, so either order works.
* :func:`download_name` and the ``*_bytes`` functions / :func:`exports`: the files the panel
  sends, byte for byte what ``trackdesigner convert`` / ``solve --out`` write.

Every bad input raises :class:`~trackdesigner.core.errors.InvalidTrackError` (a
``TrackDesignerError`` and a ``ValueError``): problems with the file itself (size, encoding,
suffix, syntax) carry the file name as their ``path``, problems inside the document the field
path (e.g. ``gates[3].position[1]``). The upload limits are the REST import's
(:data:`~trackdesigner.server.api.convert.MAX_UPLOAD_BYTES`, the same suffixes).

:class:`FilesPanel` puts the buttons into a viser GUI. Its callbacks run on viser's thread pool;
nothing escapes them (every failure becomes an error notification). The callback bodies are
plain methods taking the client, for tests and for the designer.
"""

from __future__ import annotations

import logging
import re
import threading
import unicodedata
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import PurePosixPath
from typing import Any

import viser

from trackdesigner.core.errors import InvalidTrackError, TrackDesignerError
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.track.model import Track
from trackdesigner.io.formats.crazyflie_csv import trajectory_to_crazyflie_csv
from trackdesigner.io.formats.flightgoggles import _load_yaml, track_from_flightgoggles
from trackdesigner.io.formats.lsy import track_from_lsy_toml
from trackdesigner.io.formats.track_json import (
    parse_json_text,
    track_from_dict,
    track_to_json_text,
)
from trackdesigner.io.formats.trajectory_json import trajectory_to_json_text
from trackdesigner.server.api.convert import IMPORT_SUFFIXES, MAX_UPLOAD_BYTES, YAML_SUFFIXES
from trackdesigner.server.api.errors import NotFound
from trackdesigner.server.api.store import TrackStore

__all__ = [
    "DEFAULT_GATE_LIBRARY",
    "IMPORT_SUFFIXES",
    "MAX_UPLOAD_BYTES",
    "FilesPanel",
    "FlightGogglesPair",
    "GateLibrary",
    "NeedsGateLibrary",
    "PendingChallenge",
    "crazyflie_csv_bytes",
    "download_name",
    "exports",
    "import_upload",
    "track_bytes",
    "trajectory_json_bytes",
]

log = logging.getLogger(__name__)

DEFAULT_GATE_LIBRARY = "nominal_gate_locations.yaml"
# The file picker's filter (the HTML accept attribute): the suffixes the importer reads
ACCEPT = ".json,.yaml,.yml,.toml"
MAX_SHOWN_NAME_CHARS = 100  # of an uploaded file's name, in messages
MAX_STEM_CHARS = 100  # of a download's file name, before the suffix
MAX_LABEL_NAME_CHARS = 40  # of a track name in the store dropdown
SHORT_ID_CHARS = 8
_UNSAFE = re.compile(r"[^A-Za-z0-9_-]+")
_SUFFIX = re.compile(r"(\.[A-Za-z0-9]+)+")
_WINDOWS_RESERVED = {"CON", "PRN", "AUX", "NUL", *(f"COM{i}" for i in range(1, 10)),
                     *(f"LPT{i}" for i in range(1, 10))}

Notify = Callable[[viser.ClientHandle | None, str, str, bool], None]


# --- importing ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class GateLibrary:
    """An uploaded FlightGoggles gate library (e.g. ``nominal_gate_locations.yaml``)."""

    name: str
    text: str


@dataclass(frozen=True)
class PendingChallenge:
    """A FlightGoggles challenge waiting for its gate library."""

    name: str
    text: str


class NeedsGateLibrary(InvalidTrackError):
    """A FlightGoggles challenge was uploaded with no gate library known.

    Attributes:
        challenge: The challenge (file name and text), to import once the library comes.
    """

    def __init__(self, challenge: PendingChallenge) -> None:
        self.challenge = challenge
        super().__init__(challenge.name, f"a FlightGoggles challenge needs its gate library: "
                                         f"upload the gate library ({DEFAULT_GATE_LIBRARY}) "
                                         f"first")


def _shown_name(filename: str) -> str:
    """The last component of a client's file name (a label only: never opened), shortened."""
    name = re.split(r"[\\/]", filename or "")[-1]
    return name[:MAX_SHOWN_NAME_CHARS] or "(unnamed file)"


def _text(name: str, content: bytes) -> str:
    """The UTF-8 text of an uploaded file (REST's limits and messages)."""
    if not isinstance(content, bytes | bytearray):
        raise InvalidTrackError(name, f"expected the file's bytes, got {type(content).__name__}")
    if len(content) > MAX_UPLOAD_BYTES:
        raise InvalidTrackError(name, f"file is {len(content)} bytes, over the limit of "
                                      f"{MAX_UPLOAD_BYTES} bytes")
    try:
        return bytes(content).decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InvalidTrackError(name, f"not UTF-8 text (byte {exc.start})") from None


def _relocate(exc: InvalidTrackError, file_name: str, library_name: str | None
              ) -> InvalidTrackError:
    """Whole-document errors name the file; inner ones keep their document path."""
    if exc.path in ("", "challenge"):
        return InvalidTrackError(file_name, exc.reason)
    if exc.path == "gate library":
        return InvalidTrackError(library_name or "gate library", exc.reason)
    return exc


def _is_gate_library(doc: dict[Any, Any]) -> bool:
    """True if some entry looks like ``GateN: {nominal_location: [...]}``."""
    return any(isinstance(v, dict) and "nominal_location" in v for v in doc.values())


def _yaml_upload(name: str, text: str, library: GateLibrary | None) -> Track | GateLibrary:
    try:
        doc = _load_yaml(text, "")
    except InvalidTrackError as exc:
        raise _relocate(exc, name, None) from None
    if doc is None:
        raise InvalidTrackError(name, "the file is empty")
    if not isinstance(doc, dict):
        raise InvalidTrackError(name, f"must be a YAML mapping (a FlightGoggles challenge or "
                                      f"gate library), got {type(doc).__name__}")
    if "gate_names" not in doc:
        if _is_gate_library(doc):
            return GateLibrary(name, text)
        raise InvalidTrackError(name, "neither a FlightGoggles challenge (no gate_names) nor "
                                      "a gate library (no 'GateN: {nominal_location: ...}' "
                                      "entries)")
    if library is None:
        raise NeedsGateLibrary(PendingChallenge(name, text))
    try:
        return track_from_flightgoggles(text, library.text)
    except InvalidTrackError as exc:
        raise _relocate(exc, name, library.name) from None


def import_upload(filename: str, content: bytes, library: bytes | GateLibrary | None = None
                  ) -> Track | GateLibrary:
    """The track (or FlightGoggles gate library) in one uploaded file, by its name's suffix.

    Args:
        filename: The client's file name (only its last component and suffix are used).
        content: The file's bytes (at most ``MAX_UPLOAD_BYTES``, UTF-8).
        library: The FlightGoggles gate library for a ``.yaml`` challenge (its bytes, or a
            :class:`GateLibrary` returned earlier); ignored for other files.

    Raises:
        NeedsGateLibrary: a FlightGoggles challenge and no ``library``.
        InvalidTrackError: anything else wrong, naming the file or the field.
    """
    name = _shown_name(filename)
    suffix = PurePosixPath(name).suffix.lower()
    if suffix not in IMPORT_SUFFIXES:
        raise InvalidTrackError(name, f"unsupported file name suffix {suffix or '(none)'!r}: "
                                      f"accepted are {', '.join(IMPORT_SUFFIXES)}")
    text = _text(name, content)
    if suffix in YAML_SUFFIXES:
        if library is not None and not isinstance(library, GateLibrary):
            library = GateLibrary(DEFAULT_GATE_LIBRARY, _text(DEFAULT_GATE_LIBRARY, library))
        return _yaml_upload(name, text, library)
    try:
        if suffix == ".toml":
            return track_from_lsy_toml(text, name=PurePosixPath(name).stem[:200] or None)
        return track_from_dict(parse_json_text(text))
    except InvalidTrackError as exc:
        raise _relocate(exc, name, None) from None


class FlightGogglesPair:
    """Uploads one file at a time; remembers the FlightGoggles half that came first.

    :meth:`feed` returns the :class:`Track` once it is complete (any format), the
    :class:`GateLibrary` when a library arrives with no challenge waiting, or the
    :class:`PendingChallenge` when a challenge arrives with no library known. The library stays
    remembered (for more challenges); a challenge waits until a library imports it (it keeps
    waiting if that fails, e.g. for the wrong library) or another file is opened. Thread-safe.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._library: GateLibrary | None = None
        self._pending: PendingChallenge | None = None

    @property
    def library(self) -> GateLibrary | None:
        """The remembered gate library."""
        with self._lock:
            return self._library

    @property
    def pending(self) -> PendingChallenge | None:
        """The challenge waiting for its gate library."""
        with self._lock:
            return self._pending

    def clear(self) -> None:
        """Forget both halves."""
        with self._lock:
            self._library = self._pending = None

    def feed(self, filename: str, content: bytes) -> Track | GateLibrary | PendingChallenge:
        """Import one uploaded file (see the class).

        Raises:
            InvalidTrackError: a bad file, or a waiting challenge that this library cannot
                import (both halves stay remembered).
        """
        with self._lock:
            library = self._library
        try:
            result = import_upload(filename, content, library)
        except NeedsGateLibrary as exc:
            with self._lock:
                self._pending = exc.challenge
            return exc.challenge
        if isinstance(result, Track):
            with self._lock:
                self._pending = None
            return result
        with self._lock:
            self._library = result
            pending = self._pending
        if pending is None:
            return result
        try:
            track = _yaml_upload(pending.name, pending.text, result)
        except InvalidTrackError as exc:
            raise InvalidTrackError(exc.path, f"{exc.reason} (the challenge {pending.name} "
                                              f"still waits for its gate library)") from None
        assert isinstance(track, Track)  # the pending file has gate_names
        with self._lock:
            if self._pending is pending:
                self._pending = None
        return track


# --- downloads ---------------------------------------------------------------------------------

def download_name(track_name: str, suffix: str) -> str:
    """A safe file name ``<stem><suffix>`` for a track: ASCII letters, digits, ``-`` and ``_``
    only (accents dropped, other runs become ``_``), at most 100 characters, else "track".

    Raises:
        ValueError: ``suffix`` is not like ``.json`` or ``.trajectory.json``.
    """
    if not _SUFFIX.fullmatch(suffix):
        raise ValueError(f"bad file name suffix {suffix!r}: expected e.g. '.json'")
    ascii_name = unicodedata.normalize("NFKD", track_name or "").encode("ascii", "ignore")
    stem = _UNSAFE.sub("_", ascii_name.decode("ascii"))[:MAX_STEM_CHARS].strip("_-")
    if not stem:
        stem = "track"
    if stem.upper() in _WINDOWS_RESERVED:
        stem += "_"
    return stem + suffix


def track_bytes(track: Track) -> bytes:
    """track@1 JSON of ``track``, as ``trackdesigner convert`` writes it."""
    return track_to_json_text(track).encode("utf-8")


def trajectory_json_bytes(trajectory: Trajectory) -> bytes:
    """trajectory@1 JSON, as ``trackdesigner solve --out x.json`` writes it."""
    return trajectory_to_json_text(trajectory).encode("utf-8")


def crazyflie_csv_bytes(trajectory: Trajectory) -> bytes:
    """Crazyflie CSV, as ``trackdesigner solve --out x.csv`` writes it.

    Raises:
        InvalidOptionError: the degree is over 7 (the Crazyflie limit).
    """
    return trajectory_to_crazyflie_csv(trajectory).encode("utf-8")


def exports(track: Track, trajectory: Trajectory) -> dict[str, bytes]:
    """``{"<name>.json", "<name>.trajectory.json", "<name>.csv"}`` of the design.

    Raises:
        InvalidOptionError: the trajectory's degree is over 7 (no CSV).
    """
    return {download_name(track.name, ".json"): track_bytes(track),
            download_name(track.name, ".trajectory.json"): trajectory_json_bytes(trajectory),
            download_name(track.name, ".csv"): crazyflie_csv_bytes(trajectory)}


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
                 store: Callable[[], TrackStore | None],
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
        shown = _shown_name(filename)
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
        self._export(client, "Cannot export the trajectory", trajectory_json_bytes,
                     ".trajectory.json")

    def export_crazyflie_csv(self, client: viser.ClientHandle | None) -> None:
        """Send the last good trajectory as Crazyflie CSV to ``client`` (degree <= 7)."""
        self._export(client, "Cannot export the Crazyflie CSV", crazyflie_csv_bytes, ".csv")

    def _export(self, client: viser.ClientHandle | None, title: str,
                encode: Callable[[Trajectory], bytes], suffix: str) -> None:
        design = self._design(client, title)
        if design is None:
            return
        track, traj = design
        try:
            data = encode(traj)
        except TrackDesignerError as exc:
            self._tell(client, title, str(exc), True)
            return
        self._send(client, download_name(track.name, suffix), data)

    # -- the server store -----------------------------------------------------------------------

    def _require_store(self, client: viser.ClientHandle | None, title: str
                       ) -> TrackStore | None:
        store = self._store()
        if store is None:
            self._sync_enabled(None)
            self._tell(client, title, NO_STORE_HINT, True)
        return store

    def _sync_enabled(self, store: TrackStore | None) -> None:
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
                    self.store_dropdown.value = chosen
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
