"""What the designer's Files panel reads from and sends to the browser (pure: no viser).

* :func:`import_upload` reads one uploaded file with the one track reader
  (:func:`trackdesigner.io.reader.read_track_text`: the suffixes, decoding, limits and error
  locations of the REST import). FlightGoggles needs two files, and a browser uploads one at a
  time: a YAML file is classified as a challenge or a gate library first
  (:func:`~trackdesigner.io.reader.flightgoggles_half`); a library is returned as
  :class:`GateLibrary`, a challenge without a library raises :class:`NeedsGateLibrary`.
  :class:`FlightGogglesPair` remembers whichever half came first, so either order works.
* :func:`download_name` and :func:`exports`: the files the panel sends, byte for byte what
  ``trackdesigner convert`` / ``solve --out`` write (:func:`trackdesigner.io.files.track_bytes`,
  :func:`~trackdesigner.io.files.trajectory_bytes`).

Every bad input raises :class:`~trackdesigner.core.errors.InvalidTrackError` (a
``TrackDesignerError`` and a ``ValueError``): problems with a file itself or its whole document
(size, encoding, suffix, syntax) carry the file name as their ``path``, problems inside the
document the field path (e.g. ``gates[3].position[1]``).
"""

from __future__ import annotations

import re
import threading
import unicodedata
from dataclasses import dataclass

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.track.model import Track
from trackdesigner.io.files import track_bytes, trajectory_bytes
from trackdesigner.io.formats.flightgoggles import GATE_LIBRARY
from trackdesigner.io.reader import (
    DEFAULT_GATE_LIBRARY,
    FLIGHTGOGGLES,
    MAX_UPLOAD_BYTES,
    MISSING_GATE_LIBRARY,
    TrackFileError,
    decode_text,
    file_label,
    flightgoggles_half,
    holds_track_json,
    read_track_text,
    track_format,
)

__all__ = [
    "FlightGogglesPair",
    "GateLibrary",
    "NeedsGateLibrary",
    "PendingChallenge",
    "download_name",
    "exports",
    "import_upload",
]

MAX_STEM_CHARS = 100  # of a download's file name, before the suffix
_UNSAFE = re.compile(r"[^A-Za-z0-9_-]+")
_SUFFIX = re.compile(r"(\.[A-Za-z0-9]+)+")
_WINDOWS_RESERVED = {"CON", "PRN", "AUX", "NUL", *(f"COM{i}" for i in range(1, 10)),
                     *(f"LPT{i}" for i in range(1, 10))}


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


class NeedsGateLibrary(TrackFileError):
    """A FlightGoggles challenge was uploaded with no gate library known (kind "missing").

    Attributes:
        challenge: The challenge (file name and text), to import once the library comes.
    """

    def __init__(self, challenge: PendingChallenge) -> None:
        self.challenge = challenge
        super().__init__(challenge.name, f"{MISSING_GATE_LIBRARY}: open the gate library too "
                                         f"(before or after the challenge)", "missing")


def _challenge_track(challenge: PendingChallenge, library: GateLibrary) -> Track:
    return read_track_text(challenge.text, challenge.name, gate_library_text=library.text,
                           label=challenge.name, gate_library_label=library.name,
                           max_bytes=MAX_UPLOAD_BYTES)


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
    name = file_label(filename)
    if track_format(filename, label=name) != FLIGHTGOGGLES or holds_track_json(
            decode_text(content, name, max_bytes=MAX_UPLOAD_BYTES)):  # a JSON track as .yaml
        return read_track_text(content, filename, label=name, max_bytes=MAX_UPLOAD_BYTES)
    role, text = flightgoggles_half(content, filename, label=name, max_bytes=MAX_UPLOAD_BYTES)
    if library is not None and not isinstance(library, GateLibrary):
        library = GateLibrary(DEFAULT_GATE_LIBRARY, decode_text(
            library, DEFAULT_GATE_LIBRARY, max_bytes=MAX_UPLOAD_BYTES))
    if role == GATE_LIBRARY:
        return GateLibrary(name, text)
    challenge = PendingChallenge(name, text)
    if library is None:
        raise NeedsGateLibrary(challenge)
    return _challenge_track(challenge, library)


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
            track = _challenge_track(pending, result)
        except InvalidTrackError as exc:
            raise InvalidTrackError(exc.path, f"{exc.reason} (the challenge {pending.name} "
                                              f"still waits for its gate library)") from None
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


# The trajectory downloads: (the download's suffix, the file format's suffix).
TRAJECTORY_JSON, CRAZYFLIE_CSV = (".trajectory.json", ".json"), (".csv", ".csv")


def exports(track: Track, trajectory: Trajectory) -> dict[str, bytes]:
    """``{"<name>.json", "<name>.trajectory.json", "<name>.csv"}`` of the design.

    Raises:
        InvalidOptionError: the trajectory's degree is over 7 (no CSV).
    """
    return {download_name(track.name, ".json"): track_bytes(track),
            **{download_name(track.name, download): trajectory_bytes(trajectory, fmt)
               for download, fmt in (TRAJECTORY_JSON, CRAZYFLIE_CSV)}}
