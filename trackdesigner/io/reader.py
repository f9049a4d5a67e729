"""The one track reader: a file's bytes (or text) and its name -> a :class:`Track`.

Every entry point reads tracks through :func:`read_track_text`: ``io.files.load_track`` (a
path), the REST import (``server/api/convert``, a multipart upload) and the designer's Files
panel (``server/designer/transfers``, one upload at a time). Here, once:

* the suffixes (:data:`TRACK_SUFFIXES`, any case): ``.json`` (trackdesigner/track@1),
  ``.yaml``/``.yml`` (a FlightGoggles challenge, which needs its gate library, by default
  :data:`DEFAULT_GATE_LIBRARY`) and ``.toml`` (an lsy_drone_racing level, named after the
  file's stem);
* the content first: a track@1 JSON document is read as JSON whatever its suffix
  (:func:`content_format`; JSON is YAML too, but not a FlightGoggles challenge), and a file
  its suffix's reader refuses as a whole that holds another format is refused with a rename
  ("t.json holds an lsy_drone_racing level (TOML) ...; rename it to .toml");
* the decoding (:func:`decode_text`): UTF-8 with or without a BOM, at most ``max_bytes``
  (:data:`MAX_FILE_BYTES` for files, :data:`MAX_UPLOAD_BYTES` for uploads);
* where errors point. Problems with a file itself (suffix, size, encoding, a missing or needless
  gate library) are :class:`TrackFileError` located at that file's label; errors about a whole
  document (its syntax) are located at its label too; errors inside a document keep their
  field path (e.g. ``gates[3].position[1]``) and get a note naming the file. A label is the
  file's name (its last component, at most 100 characters) unless the caller gives one (the
  path for files, the form field for REST).

No file access here (see :mod:`trackdesigner.io.files`).
"""

from __future__ import annotations

import json
import re
import tomllib
from collections.abc import Callable
from pathlib import PurePosixPath
from typing import Any

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.track.model import Track
from trackdesigner.io.formats.flightgoggles import flightgoggles_role, track_from_flightgoggles
from trackdesigner.io.formats.lsy import track_from_lsy_toml
from trackdesigner.io.formats.track_json import track_from_json_text

TRACK_JSON, FLIGHTGOGGLES, LSY = "track@1", "flightgoggles", "lsy"
FORMAT_OF_SUFFIX = {".json": TRACK_JSON, ".yaml": FLIGHTGOGGLES, ".yml": FLIGHTGOGGLES,
                    ".toml": LSY}
TRACK_SUFFIXES = tuple(FORMAT_OF_SUFFIX)  # (".json", ".yaml", ".yml", ".toml")
FLIGHTGOGGLES_SUFFIXES = tuple(s for s, f in FORMAT_OF_SUFFIX.items() if f == FLIGHTGOGGLES)
DEFAULT_GATE_LIBRARY = "nominal_gate_locations.yaml"
MAX_FILE_BYTES = 20 * 1024 * 1024  # a track file on disk
MAX_UPLOAD_BYTES = 2 * 1024 * 1024  # an uploaded track file (REST import, designer)
MAX_LABEL_CHARS = 100  # of a file name, in errors
MAX_STEM_CHARS = 200  # of an lsy track's name, taken from its file name
MISSING_GATE_LIBRARY = (f"a FlightGoggles challenge (.yaml) needs its gate library (e.g. "
                        f"{DEFAULT_GATE_LIBRARY})")
NEEDLESS_GATE_LIBRARY = "the gate library is only for a FlightGoggles .yaml challenge"

# Whole-document error paths of the format readers: "" (any), the FlightGoggles halves.
_DOCUMENT, _CHALLENGE, _GATE_LIBRARY = "", "challenge", "gate library"


class TrackFileError(InvalidTrackError):
    """A problem with a track file itself, before (or instead of) reading its document.

    Attributes:
        kind: ``"suffix"`` (not one of :data:`TRACK_SUFFIXES`), ``"too_large"``,
            ``"encoding"`` (not UTF-8), ``"missing"`` (a FlightGoggles challenge without its
            gate library) or ``"needless"`` (a gate library for another format).
    """

    def __init__(self, path: str, reason: str, kind: str) -> None:
        super().__init__(path, reason)
        self.kind = kind


def base_name(file_name: str | None) -> str:
    """The last component of a file name, ``/`` or ``\\`` separated (a label: never opened)."""
    return re.split(r"[\\/]", file_name or "")[-1]


def file_label(file_name: str | None) -> str:
    """How errors name a file: its last component, shortened, else "(unnamed file)"."""
    return base_name(file_name)[:MAX_LABEL_CHARS] or "(unnamed file)"


def track_format(file_name: str | None, *, label: str | None = None) -> str:
    """The format of a track file by its name's suffix (any case): :data:`TRACK_JSON`,
    :data:`FLIGHTGOGGLES` or :data:`LSY`.

    Raises:
        TrackFileError: (kind ``"suffix"``) not one of :data:`TRACK_SUFFIXES`.
    """
    suffix = PurePosixPath(base_name(file_name)).suffix.lower()
    if suffix not in FORMAT_OF_SUFFIX:
        raise TrackFileError(label or file_label(file_name),
                             f"unsupported file name suffix {suffix or '(none)'!r}: accepted "
                             f"are {', '.join(TRACK_SUFFIXES)}", "suffix")
    return FORMAT_OF_SUFFIX[suffix]


def too_large(max_bytes: int, size: int | None = None) -> str:
    """The reason a file over ``max_bytes`` is refused (its ``size`` where it is known)."""
    return (f"file is {size} bytes, over the limit of {max_bytes} bytes" if size is not None
            else f"file is over the limit of {max_bytes} bytes")


def decode_text(content: bytes | bytearray | str, label: str, *,
                max_bytes: int = MAX_FILE_BYTES,
                error: Callable[[str, str], Exception] | None = None) -> str:
    """The UTF-8 text of a file's bytes (a BOM is dropped; text is taken as it is, less a BOM).

    Raises:
        TrackFileError: (or ``error(label, reason)``, e.g. for a trajectory file) more than
            ``max_bytes`` bytes (kind ``"too_large"``; they may be a capped read, so the
            message gives only the limit), bytes that are not UTF-8, or neither bytes nor text
            (kind ``"encoding"``).
    """
    def fail(reason: str, kind: str) -> Exception:
        return TrackFileError(label, reason, kind) if error is None else error(label, reason)

    if isinstance(content, str):
        return content.removeprefix("\ufeff")
    if not isinstance(content, bytes | bytearray):
        raise fail(f"expected the file's bytes, got {type(content).__name__}", "encoding")
    if len(content) > max_bytes:
        raise fail(too_large(max_bytes), "too_large")
    try:
        return bytes(content).decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise fail(f"not UTF-8 text (byte {exc.start})", "encoding") from None


def flightgoggles_half(content: bytes | bytearray | str, file_name: str | None, *,
                       label: str | None = None, max_bytes: int = MAX_FILE_BYTES
                       ) -> tuple[str, str]:
    """``(role, text)`` of one FlightGoggles file (for uploads that come one at a time): its
    text and whether it is the challenge or the gate library
    (:func:`~trackdesigner.io.formats.flightgoggles.flightgoggles_role`).

    Raises:
        TrackFileError: not a .yaml/.yml name (kind ``"suffix"``), too large, not UTF-8.
        InvalidTrackError: (at ``label``) bad YAML, empty, or neither half.
    """
    label = label or file_label(file_name)
    if track_format(file_name, label=label) != FLIGHTGOGGLES:
        raise TrackFileError(label, f"not a FlightGoggles file: accepted are "
                                    f"{', '.join(FLIGHTGOGGLES_SUFFIXES)}", "suffix")
    text = decode_text(content, label, max_bytes=max_bytes)
    try:
        return flightgoggles_role(text), text
    except InvalidTrackError as exc:
        raise _located(exc, label, label) from None


def _located(exc: InvalidTrackError, label: str, library_label: str) -> InvalidTrackError:
    """A format reader's whole-document error located at its file's label (else ``exc``)."""
    if exc.path in (_DOCUMENT, _CHALLENGE):
        return InvalidTrackError(label, exc.reason)
    if exc.path == _GATE_LIBRARY:
        return InvalidTrackError(library_label, exc.reason)
    return exc


FORMAT_WORDS = {TRACK_JSON: "a trackdesigner track (JSON)",
                FLIGHTGOGGLES: "a FlightGoggles challenge (YAML)",
                LSY: "an lsy_drone_racing level (TOML)"}
SUFFIX_OF_FORMAT = {TRACK_JSON: ".json", FLIGHTGOGGLES: ".yaml", LSY: ".toml"}


def holds_track_json(text: str) -> bool:
    """Whether ``text`` is a JSON object with a ``gates`` list or a trackdesigner ``format``
    (a track@1 document, whatever its file is called; JSON is YAML too, but not a
    FlightGoggles challenge)."""
    stripped = text.lstrip()
    if not stripped.startswith("{"):
        return False
    try:
        doc = json.loads(stripped)
    except (ValueError, RecursionError):
        return False
    if not isinstance(doc, dict):
        return False
    fmt = doc.get("format")
    return isinstance(doc.get("gates"), list) or (
        isinstance(fmt, str) and fmt.startswith("trackdesigner/track"))


def content_format(text: str, file_name: str | None, *, label: str | None = None) -> str:
    """The format to read ``text`` in: :data:`TRACK_JSON` if it holds a track@1 document
    (:func:`holds_track_json`) whatever the suffix, else the suffix's (:func:`track_format`)."""
    fmt = track_format(file_name, label=label)
    return TRACK_JSON if fmt != TRACK_JSON and holds_track_json(text) else fmt


def sniffed_format(text: str) -> str | None:
    """Which other format ``text`` parses as, for a file its suffix's reader cannot read:
    :data:`LSY` (TOML with ``[env.track]``/gates), :data:`FLIGHTGOGGLES` (YAML with
    ``gate_names``) or :data:`TRACK_JSON`; None if none."""
    if holds_track_json(text):
        return TRACK_JSON
    try:
        doc: Any = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, ValueError, RecursionError):
        doc = None
    if isinstance(doc, dict) and (
            (isinstance(doc.get("env"), dict) and "track" in doc["env"]) or "track" in doc):
        return LSY
    try:
        return FLIGHTGOGGLES if flightgoggles_role(text) == "challenge" else None
    except InvalidTrackError:
        return None


def _misnamed(label: str, fmt: str, text: str) -> InvalidTrackError | None:
    """An error "X.json holds an lsy_drone_racing level (TOML); rename it to .toml" when
    ``text``, which the reader of ``fmt`` (the suffix's) refused as a whole, is another
    format's; None otherwise."""
    other = sniffed_format(text)
    if other is None or other == fmt:
        return None
    return TrackFileError(label, f"holds {FORMAT_WORDS[other]}, not "
                                 f"{FORMAT_WORDS[fmt]} as its suffix says; rename it to "
                                 f"{SUFFIX_OF_FORMAT[other]}", "suffix")


def read_track_text(content: bytes | bytearray | str, file_name: str | None, *,
                    gate_library_text: bytes | bytearray | str | None = None,
                    label: str | None = None, gate_library_label: str | None = None,
                    max_bytes: int = MAX_FILE_BYTES) -> Track:
    """The track in a file's ``content``, by the suffix of ``file_name`` (see the module).

    Args:
        content: The file's bytes (decoded by :func:`decode_text`) or text.
        file_name: The file's name or path: its suffix picks the format, its stem names an lsy
            track (at most 200 characters); never opened.
        gate_library_text: The FlightGoggles gate library (bytes or text); required for a
            challenge, refused for other formats.
        label: Where errors about the file point (default: :func:`file_label`).
        gate_library_label: Where errors about the gate library point (default
            :data:`DEFAULT_GATE_LIBRARY`).
        max_bytes: The size limit of each file's bytes.

    Raises:
        TrackFileError: the suffix, the size or encoding of a file, or the gate library
            missing for a challenge / given for another format.
        InvalidTrackError: a bad document (naming the file, or the field with a note).
    """
    label = label or file_label(file_name)
    library_label = gate_library_label or DEFAULT_GATE_LIBRARY
    fmt = track_format(file_name, label=label)
    text = decode_text(content, label, max_bytes=max_bytes)
    if fmt != TRACK_JSON and holds_track_json(text):
        if gate_library_text is not None:
            raise TrackFileError(library_label, f"{NEEDLESS_GATE_LIBRARY}, and {label} holds "
                                                f"{FORMAT_WORDS[TRACK_JSON]}", "needless")
        fmt = TRACK_JSON  # JSON is YAML too: read as what it is
    if fmt == FLIGHTGOGGLES and gate_library_text is None:
        raise TrackFileError(library_label, MISSING_GATE_LIBRARY, "missing")
    if fmt != FLIGHTGOGGLES and gate_library_text is not None:
        raise TrackFileError(library_label, NEEDLESS_GATE_LIBRARY, "needless")
    try:
        if fmt == TRACK_JSON:
            return track_from_json_text(text)
        if fmt == LSY:
            stem = PurePosixPath(base_name(file_name)).stem[:MAX_STEM_CHARS]
            return track_from_lsy_toml(text, name=stem or None)
        assert gate_library_text is not None
        library = decode_text(gate_library_text, library_label, max_bytes=max_bytes)
        return track_from_flightgoggles(text, library)
    except TrackFileError:
        raise
    except InvalidTrackError as exc:
        located = _located(exc, label, library_label)
        if located is not exc:
            misnamed = _misnamed(label, fmt, text) if exc.path in (_DOCUMENT, _CHALLENGE) else None
            raise (misnamed or located) from None
        exc.add_note(f"while reading the track file {file_name or label}")
        raise


__all__ = [
    "DEFAULT_GATE_LIBRARY",
    "FLIGHTGOGGLES",
    "FLIGHTGOGGLES_SUFFIXES",
    "LSY",
    "MAX_FILE_BYTES",
    "MAX_UPLOAD_BYTES",
    "TRACK_JSON",
    "TRACK_SUFFIXES",
    "TrackFileError",
    "content_format",
    "decode_text",
    "file_label",
    "flightgoggles_half",
    "holds_track_json",
    "read_track_text",
    "track_format",
]
