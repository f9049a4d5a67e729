"""Server settings (the CLI fills them; tests build their own)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import platformdirs

MAX_BODY_BYTES = 2 * 1024 * 1024
MAX_STREAM_CLIENTS = 16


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
        token: With a token, every route but ``GET /health`` (and the docs and the index
            page) needs ``Authorization: Bearer TOKEN``; ``/live/stream`` also takes
            ``?token=``. None: the API is open. Kept out of the repr (and so out of logs).
        max_stream_clients: At most this many ``/live/stream`` subscribers at once; more are
            closed with code 1013 (try again later).
        sweep_workers: Each sweep runs on this many processes (1: in the server's process,
            one run after the other); one sweep runs at a time.
        sweep_queue: At most this many sweeps wait for the sweep thread; more get 429.
    """

    data_dir: Path = field(default_factory=default_data_dir)
    max_body_bytes: int = MAX_BODY_BYTES
    simulation_workers: int = 1
    simulation_queue: int = 16
    live: bool = True
    live_rate_hz: float = 30.0
    cors_origins: tuple[str, ...] = ()
    designer_url: str | None = None
    token: str | None = field(default=None, repr=False)
    max_stream_clients: int = MAX_STREAM_CLIENTS
    sweep_workers: int = 1
    sweep_queue: int = 4
