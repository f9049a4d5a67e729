"""The FastAPI application: ``create_app(settings)`` builds it; nothing runs at import time.

Resources (the track store, the simulation worker pool, the live flight) are created in the
lifespan and reached by the routes through ``request.app.state`` (see ``deps.py``).
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import TYPE_CHECKING

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware

from trackdesigner import __version__
from trackdesigner.server.api.errors import install_error_handlers
from trackdesigner.server.api.limits import BodySizeLimit
from trackdesigner.server.api.settings import Settings

if TYPE_CHECKING:
    from trackdesigner.server.api.live import LiveSession
    from trackdesigner.server.api.store import Store


def create_app(settings: Settings | None = None, live_session: LiveSession | None = None,
               store: Store | None = None) -> FastAPI:
    """The REST API (and, when ``settings.live``, the live flight and its stream).

    ``live_session``: a flight owned by someone else (the 3D designer's) to serve on ``/live``
    instead of creating one; its owner starts and stops it. ``store``: the track store to
    serve (the designer's, so both see the same tracks); by default one in
    ``settings.data_dir/tracks``, made when the app starts."""
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        from trackdesigner.server.api.jobs import SimulationJobs
        from trackdesigner.server.api.live import LiveSession
        from trackdesigner.server.api.store import TrackStore

        app.state.settings = settings
        app.state.store = store if store is not None else TrackStore(settings.data_dir / "tracks")
        app.state.jobs = SimulationJobs(settings.simulation_workers, settings.simulation_queue)
        own_live = live_session is None
        app.state.live = (LiveSession(app.state.store, rate_hz=settings.live_rate_hz,
                                      run=settings.live) if own_live else live_session)
        if own_live:
            app.state.live.start()
        try:
            yield
        finally:
            if own_live:
                app.state.live.stop()
            app.state.jobs.shutdown()

    app = FastAPI(title="trackdesigner", version=__version__, lifespan=lifespan,
                  description="Drone-racing tracks, minimum-snap trajectories, simulated "
                              "flights with LQR and MPC, and the live flight.")
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=list(settings.cors_origins),
                           allow_methods=["*"], allow_headers=["*"])
    install_error_handlers(app)
    from trackdesigner.server.api.routes import live, meta, simulations, tracks

    for module in (meta, tracks, simulations, live):
        app.include_router(module.router)
    return app
