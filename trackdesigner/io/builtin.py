"""The built-in default track (package data), used by the CLI, the benchmarks and the UI."""

from __future__ import annotations

from importlib import resources

from trackdesigner.core.track.model import Track
from trackdesigner.io.formats.track_json import track_from_json_text

DEFAULT_TRACK_FILE = "default_track.json"


def default_track() -> Track:
    """The 15-gate closed course shipped with the package ("Lakeside 15")."""
    text = resources.files("trackdesigner").joinpath("data", DEFAULT_TRACK_FILE).read_text("utf-8")
    return track_from_json_text(text)
