"""Reading and writing track and trajectory files (the only file access of the package's formats).

Tracks are read by :func:`trackdesigner.io.reader.read_track_text` (the one track reader, also
behind the REST import and the designer's uploads): ``.json`` (trackdesigner/track@1),
``.yaml``/``.yml`` (a FlightGoggles challenge; its gate library ``nominal_gate_locations.yaml``
is looked up beside it unless given) and ``.toml`` (an lsy_drone_racing level). Errors are
:class:`InvalidTrackError`: problems with a file itself or its whole document carry the file's
path as their ``path``; problems inside the document carry the field path, and the file name
in an exception note. The bytes a file gets (:func:`track_bytes`, :func:`trajectory_bytes`)
are also what the designer's downloads send. Writes are atomic: a crash leaves either the old
file or the new one, never a torn file.
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
import tempfile
from importlib import resources
from pathlib import Path
from typing import Any

from trackdesigner.core.errors import InvalidOptionError, InvalidTrackError, InvalidTrajectoryError
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.track.model import Track
from trackdesigner.io.formats.crazyflie_csv import (
    trajectory_from_crazyflie_csv,
    trajectory_to_crazyflie_csv,
)
from trackdesigner.io.formats.track_json import track_to_json_text
from trackdesigner.io.formats.trajectory_json import (
    trajectory_from_json_text,
    trajectory_to_json_text,
)
from trackdesigner.io.reader import (
    DEFAULT_GATE_LIBRARY,
    FLIGHTGOGGLES,
    MAX_FILE_BYTES,
    TRACK_SUFFIXES,
    content_format,
    decode_text,
    read_track_text,
    too_large,
    track_format,
)

MAX_TRAJECTORY_FILE_BYTES = 200 * 1024 * 1024  # 100,000 segments of degree 7: ~56 MB of JSON
TRAJECTORY_SUFFIXES = (".json", ".csv")
NEW_FILE_MODE = 0o644

PathLike = str | os.PathLike[str]


def read_text_file(path: PathLike, error: type[Exception] = InvalidTrackError,
                   max_bytes: int = MAX_FILE_BYTES) -> str:
    """The UTF-8 text of ``path``; missing, unreadable, non-text or too large (default 20 MB)
    files are refused with ``error(str(path), reason)``."""
    p = Path(path)
    try:
        info = p.stat()
    except FileNotFoundError:
        raise error(str(p), "no such file") from None
    except OSError as exc:
        raise error(str(p), f"cannot read: {exc.strerror or exc}") from None
    if stat.S_ISDIR(info.st_mode):
        raise error(str(p), "is a directory, not a file")
    if info.st_size > max_bytes:
        raise error(str(p), too_large(max_bytes, info.st_size))
    try:
        with p.open("rb") as fh:
            data = fh.read(max_bytes + 1)  # more than max_bytes: grew since stat, or a pipe
    except OSError as exc:
        raise error(str(p), f"cannot read: {exc.strerror or exc}") from None
    return decode_text(data, str(p), max_bytes=max_bytes, error=error)


def _suffix(path: Path) -> str:
    return path.suffix.lower()


def load_track(path: PathLike, *, gate_library: PathLike | None = None) -> Track:
    """The track in ``path``, by suffix: .json (track@1), .yaml/.yml (FlightGoggles challenge
    with ``gate_library``, default ``nominal_gate_locations.yaml`` beside it), .toml (lsy level;
    the track is named after the file's stem). See :func:`~trackdesigner.io.reader.read_track_text`.

    Raises:
        InvalidTrackError: unknown suffix, missing/unreadable/oversized file, a gate library for
            another format than FlightGoggles, or a bad document.
    """
    p = Path(path)
    track_format(str(p), label=str(p))  # before reading anything
    text = read_text_file(p)
    fmt = content_format(text, str(p), label=str(p))  # a JSON track saved as .yaml is JSON
    library = Path(gate_library) if gate_library is not None else (
        p.parent / DEFAULT_GATE_LIBRARY if fmt == FLIGHTGOGGLES else None)
    if gate_library is None and library is not None and not library.exists():
        raise InvalidTrackError(str(library), f"no such file: {p} is read as a FlightGoggles "
                                              f"challenge (by its suffix), which needs its gate "
                                              f"library, by default {DEFAULT_GATE_LIBRARY} "
                                              f"beside it; give another with --gate-library "
                                              f"FILE")
    library_text = read_text_file(library) if library is not None else None
    return read_track_text(text, str(p), gate_library_text=library_text, label=str(p),
                           gate_library_label=None if library is None else str(library))


def load_trajectory(path: PathLike, *, gate_times: Any = None) -> Trajectory:
    """The trajectory in ``path``: .json (trajectory@1) or .csv (Crazyflie; ``gate_times``
    optional, the CSV does not store them).

    Raises:
        InvalidTrajectoryError: unknown suffix, unreadable file, or a bad document.
    """
    p = Path(path)
    suffix = _suffix(p)
    if suffix not in TRAJECTORY_SUFFIXES:
        raise InvalidTrajectoryError(str(p), f"unsupported suffix {suffix or '(none)'!r}: "
                                             f"accepted are {', '.join(TRAJECTORY_SUFFIXES)}")
    text = read_text_file(p, InvalidTrajectoryError, MAX_TRAJECTORY_FILE_BYTES)
    try:
        if suffix == ".json":
            return trajectory_from_json_text(text)
        return trajectory_from_crazyflie_csv(text, gate_times=gate_times)
    except InvalidTrajectoryError as exc:
        exc.add_note(f"while reading the trajectory file {p}")
        raise


def atomic_write_text(path: PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_write_bytes`)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_bytes(path: PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically.

    The data goes to a temporary file in the same directory, which is flushed and fsynced, then
    renamed over ``path`` (``os.replace``) and the directory fsynced. On any failure the
    temporary file is removed and a previous ``path`` is left untouched. An existing file's
    permission bits are kept; a new file gets 0o644.
    """
    p = Path(path)
    directory = p.parent if str(p.parent) else Path(".")
    try:
        mode = stat.S_IMODE(p.stat().st_mode)
    except FileNotFoundError:
        mode = NEW_FILE_MODE
    try:
        fd, tmp_name = tempfile.mkstemp(dir=directory, prefix=f".{p.name}.", suffix=".tmp")
    except OSError as exc:  # name the file asked for, not the temporary one
        raise OSError(exc.errno, exc.strerror, str(p)) from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp_name, mode)
        os.replace(tmp_name, p)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp_name)
        if isinstance(exc, OSError):  # name the file asked for, not the temporary one
            raise OSError(exc.errno, exc.strerror, str(p)) from None
        raise
    fsync_directory(directory)


def fsync_directory(directory: Path) -> None:
    """Make the rename durable; a no-op where directories cannot be opened (Windows)."""
    try:
        dir_fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        with contextlib.suppress(OSError):
            os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def save_track(path: PathLike, track: Track) -> None:
    """Write ``track`` as trackdesigner/track@1 JSON (the suffix must be .json), atomically."""
    p = Path(path)
    if _suffix(p) != ".json":
        raise InvalidOptionError(f"cannot save a track as {_suffix(p) or '(no suffix)'!r}: "
                                 f"tracks are saved as .json (trackdesigner/track@1)")
    atomic_write_bytes(p, track_bytes(track))


def save_trajectory(path: PathLike, traj: Trajectory) -> None:
    """Write ``traj`` as trajectory@1 JSON (.json) or Crazyflie CSV (.csv), atomically.

    Raises:
        InvalidOptionError: another suffix, or a degree > 7 for CSV.
    """
    p = Path(path)
    atomic_write_bytes(p, trajectory_bytes(traj, _suffix(p)))


def track_bytes(track: Track) -> bytes:
    """What :func:`save_track` writes: track@1 JSON, UTF-8."""
    return track_to_json_text(track).encode("utf-8")


def trajectory_bytes(traj: Trajectory, suffix: str) -> bytes:
    """What :func:`save_trajectory` writes for a file with ``suffix`` (any case): trajectory@1
    JSON (.json) or Crazyflie CSV (.csv), UTF-8.

    Raises:
        InvalidOptionError: another suffix, or a degree > 7 for CSV.
    """
    suffix = suffix.lower()
    if suffix == ".json":
        text = trajectory_to_json_text(traj)
    elif suffix == ".csv":
        text = trajectory_to_crazyflie_csv(traj)
    else:
        raise InvalidOptionError(f"cannot save a trajectory as {suffix or '(no suffix)'!r}: "
                                 f"accepted are {', '.join(TRAJECTORY_SUFFIXES)}")
    return text.encode("utf-8")


def track_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of trackdesigner/track@1, from the package data."""
    text = resources.files("trackdesigner").joinpath("data/track.schema.json").read_text(
        encoding="utf-8")
    return json.loads(text)


__all__ = [
    "DEFAULT_GATE_LIBRARY",
    "MAX_FILE_BYTES",
    "MAX_TRAJECTORY_FILE_BYTES",
    "TRACK_SUFFIXES",
    "TRAJECTORY_SUFFIXES",
    "atomic_write_bytes",
    "atomic_write_text",
    "load_track",
    "load_trajectory",
    "read_text_file",
    "save_track",
    "save_trajectory",
    "track_bytes",
    "track_schema",
    "trajectory_bytes",
]
