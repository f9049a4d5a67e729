"""The FastAPI application: ``create_app(settings)`` builds it; nothing runs at import time.

Resources (the track store, the simulation worker pool, the live flight, the stream's
subscriber slots) are created in the lifespan and reached by the routes through
``request.app.state`` (see ``deps.py``). With ``settings.token``, every route but
``GET /health`` (and the index page and the docs, served offline by ``docs.py``) needs it
(see ``auth.py``).
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import TYPE_CHECKING

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware

from trackdesigner import __version__
from trackdesigner.server.api import docs
from trackdesigner.server.api.auth import TokenAuth, token_dependency
from trackdesigner.server.api.docs import install_docs
from trackdesigner.server.api.errors import install_error_handlers
from trackdesigner.server.api.limits import BodySizeLimit, StreamSlots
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
        from trackdesigner.server.api.sweep_jobs import SweepJobs

        app.state.settings = settings
        app.state.store = store if store is not None else TrackStore(settings.data_dir / "tracks")
        app.state.jobs = SimulationJobs(settings.simulation_workers, settings.simulation_queue)
        app.state.sweeps = SweepJobs(1, settings.sweep_queue,
                                     sweep_workers=settings.sweep_workers)
        app.state.stream_slots = StreamSlots(settings.max_stream_clients)
        own_live = live_session is None
        app.state.live = (LiveSession(app.state.store, rate_hz=settings.live_rate_hz,
                                      run=settings.live) if own_live else live_session)
        if own_live:
            app.state.live.start()
        try:
            yield
        finally:
            if own_live:
                from trackdesigner.server.api.live import SHUTDOWN_JOIN_S

                app.state.live.stop(SHUTDOWN_JOIN_S)
            app.state.sweeps.shutdown()
            app.state.jobs.shutdown()

    app = FastAPI(title="trackdesigner", version=__version__, lifespan=lifespan,
                  description="Drone-racing tracks, minimum-snap trajectories, simulated "
                              "flights with LQR and MPC, and the live flight.",
                  docs_url=None, redoc_url=None)  # served from the package (docs.py)
    install_docs(app)
    # The last added runs first: CORS (its preflights need no token, and a 401 carries its
    # headers), then the token (before any body is read), then the body limit.
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    if settings.token is not None:
        open_paths = frozenset(p for p in ("/health", "/", app.openapi_url, *docs.OPEN_PATHS)
                               if p is not None)
        app.add_middleware(TokenAuth, token=settings.token, open_paths=open_paths,
                           open_prefixes=(docs.ASSETS_URL,))
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=list(settings.cors_origins),
                           allow_methods=["*"], allow_headers=["*"])
    install_error_handlers(app)
    from trackdesigner.server.api.routes import live, meta, simulations, sweeps, tracks

    guarded = [token_dependency(settings.token)] if settings.token is not None else []
    app.include_router(meta.router)  # /health and the index page: open
    for router in (tracks.router, simulations.router, sweeps.router, live.router):
        app.include_router(router, dependencies=guarded)
    app.include_router(live.stream_router)  # checks the token itself (WebSocket close codes)
    return app
