"""Server settings (the CLI fills them; tests build their own)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import platformdirs

MAX_BODY_BYTES = 2 * 1024 * 1024


def default_data_dir() -> Path:
    """The user's data directory for trackdesigner (tracks live under ``tracks/``)."""
    return Path(platformdirs.user_data_dir("trackdesigner", appauthor=False))


@dataclass(frozen=True)
class Settings:
    """Everything the app factory needs.

    Attributes:
        data_dir: Where the track store lives (one JSON file per track under ``tracks/``).
        max_body_bytes: Larger request bodies get 413.
        simulation_workers: Simulations run in this many worker threads at once.
        simulation_queue: At most this many simulations wait; more get 429.
        live: Run the live flight (MPC on the live track, in real time) in a thread.
        live_rate_hz: Messages per second on ``/live/stream``.
        cors_origins: Allowed CORS origins (empty: CORS off).
        designer_url: URL of the 3D designer when it runs beside the API (for the index page).
    """

    data_dir: Path = field(default_factory=default_data_dir)
    max_body_bytes: int = MAX_BODY_BYTES
    simulation_workers: int = 1
    simulation_queue: int = 16
    live: bool = True
    live_rate_hz: float = 30.0
    cors_origins: tuple[str, ...] = ()
    designer_url: str | None = None
