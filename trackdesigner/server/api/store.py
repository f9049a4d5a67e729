"""The track store: one ``<id>.json`` file (trackdesigner/track@1) per track in one directory.

Ids are generated here (``uuid4().hex``), never taken from a request, and an id is only ever
turned into a file name after it matched :data:`ID_PATTERN`; anything else is "not found"
without touching the filesystem. Writes go through :func:`trackdesigner.io.files.atomic_write_text`
(temporary file, fsync, rename), so a crash or a ``kill -9`` leaves either the old file or the
new one. The temporary files such a crash leaves behind (``.<name>.*.tmp``) are never read as
tracks and are removed when the store starts.

The store keeps every track in memory (an index guarded by one lock) and is safe to use from
many threads. One directory belongs to one server process: two processes sharing a directory
would each see only their own changes until restarted.
"""

from __future__ import annotations

import contextlib
import re
import threading
import uuid
from pathlib import Path
from typing import Any, Protocol

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.track.model import Track
from trackdesigner.io.files import atomic_write_text, fsync_directory, read_text_file
from trackdesigner.io.formats.track_json import (
    track_from_json_text,
    track_to_dict,
    track_to_json_text,
)
from trackdesigner.server.api.errors import NotFound

ID_PATTERN = re.compile(r"[0-9a-f]{32}")
TRACK_SUFFIX = ".json"
TEMP_SUFFIX = ".tmp"
_SHOWN_ID_CHARS = 64


class Store(Protocol):
    """What the routes, the live flight and the designer need of a track store."""

    def create(self, track: Track) -> str: ...

    def get(self, ident: str) -> Track: ...

    def document(self, ident: str) -> dict[str, Any]: ...

    def put(self, ident: str, track: Track) -> None: ...

    def delete(self, ident: str) -> None: ...

    def list(self) -> list[dict[str, Any]]: ...


def is_track_id(value: object) -> bool:
    """True for a well-formed track id (32 lower-case hex digits)."""
    return isinstance(value, str) and ID_PATTERN.fullmatch(value) is not None


class TrackStore:
    """Tracks by id, persisted as one JSON file each under ``directory``.

    Attributes:
        directory: Where the track files live (created if missing).
        skipped: ``(file name, reason)`` of every entry of the directory that was not loaded at
            start-up (a foreign file name, an unreadable or invalid track file).
        removed_temp_files: Names of the leftover temporary files removed at start-up.
    """

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        self._tracks: dict[str, Track] = {}
        self._pending: set[str] = set()
        self.skipped: list[tuple[str, str]] = []
        self.removed_temp_files: list[str] = []
        self._scan()

    # -- start-up -----------------------------------------------------------------------------

    def _scan(self) -> None:
        with self._lock:
            for entry in sorted(self.directory.iterdir(), key=lambda p: p.name):
                name = entry.name
                if name.endswith(TEMP_SUFFIX):
                    # A write that never reached its rename (crash, kill -9): never a track.
                    try:
                        entry.unlink()
                        self.removed_temp_files.append(name)
                    except OSError as exc:
                        self.skipped.append((name, f"leftover temporary file, cannot remove: "
                                                   f"{exc.strerror or exc}"))
                    continue
                ident = name[: -len(TRACK_SUFFIX)] if name.endswith(TRACK_SUFFIX) else ""
                if not is_track_id(ident):
                    self.skipped.append((name, "not a track file name (<32 hex digits>.json)"))
                    continue
                try:
                    self._tracks[ident] = track_from_json_text(read_text_file(entry))
                except InvalidTrackError as exc:
                    self.skipped.append((name, str(exc)))

    # -- helpers ------------------------------------------------------------------------------

    def _path(self, ident: str) -> Path:
        """The file of a *validated* id (callers check :func:`is_track_id` first)."""
        return self.directory / f"{ident}{TRACK_SUFFIX}"

    @staticmethod
    def _not_found(ident: object) -> NotFound:
        shown = ident[:_SHOWN_ID_CHARS] if isinstance(ident, str) else type(ident).__name__
        return NotFound("track", shown)

    def _require(self, ident: object) -> str:
        """``ident`` if it is a known id (call with the lock held), else NotFound."""
        if not is_track_id(ident) or ident not in self._tracks:
            raise self._not_found(ident)
        return ident  # (a str: is_track_id checked it)

    # -- the API ------------------------------------------------------------------------------

    def create(self, track: Track) -> str:
        """Store ``track`` under a new id and return the id."""
        text = track_to_json_text(track)
        with self._lock:
            ident = uuid.uuid4().hex
            while ident in self._tracks or ident in self._pending:  # pragma: no cover
                ident = uuid.uuid4().hex
            # Reserved, but invisible until its file exists: the (fsyncing) writes of new
            # tracks run in parallel, and nobody can delete a track before it is written.
            self._pending.add(ident)
        try:
            atomic_write_text(self._path(ident), text)
        except BaseException:
            with self._lock:
                self._pending.discard(ident)
            raise
        with self._lock:
            self._pending.discard(ident)
            self._tracks[ident] = track
        return ident

    def get(self, ident: str) -> Track:
        """The track with id ``ident``.

        Raises:
            NotFound: an unknown or malformed id.
        """
        with self._lock:
            return self._tracks[self._require(ident)]

    def document(self, ident: str) -> dict[str, Any]:
        """``{"id": ident, **track@1 document}`` (a fresh dict the caller may change)."""
        track = self.get(ident)
        return {"id": ident, **track_to_dict(track)}

    def put(self, ident: str, track: Track) -> None:
        """Replace the track with id ``ident`` (which must exist)."""
        text = track_to_json_text(track)
        with self._lock:  # held over the write: a concurrent delete cannot be undone by it
            ident = self._require(ident)
            atomic_write_text(self._path(ident), text)
            self._tracks[ident] = track

    def delete(self, ident: str) -> None:
        """Remove the track with id ``ident`` and its file."""
        with self._lock:
            ident = self._require(ident)
            with contextlib.suppress(FileNotFoundError):
                self._path(ident).unlink()
            del self._tracks[ident]
        fsync_directory(self.directory)

    def list(self) -> list[dict[str, Any]]:
        """``{"id", "name", "gate_count"}`` of every track, sorted by name then id."""
        with self._lock:
            items = [(t.name, ident, len(t.gates)) for ident, t in self._tracks.items()]
        return [{"id": ident, "name": name, "gate_count": n}
                for name, ident, n in sorted(items)]

    def __len__(self) -> int:
        with self._lock:
            return len(self._tracks)

    def __contains__(self, ident: object) -> bool:
        with self._lock:
            return is_track_id(ident) and ident in self._tracks
