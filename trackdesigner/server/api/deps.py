"""Route dependencies as typed ``Annotated`` aliases (resources created in the app's lifespan
and kept on ``app.state``)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated

from fastapi import Depends, Request

if TYPE_CHECKING:  # the routes see these types; at run time FastAPI only calls the functions
    from trackdesigner.server.api.jobs import SimulationJobs
    from trackdesigner.server.api.live import LiveSession
    from trackdesigner.server.api.settings import Settings
    from trackdesigner.server.api.store import Store


def _store(request: Request) -> Store:
    return request.app.state.store  # starlette's state is untyped (Any)


def _jobs(request: Request) -> SimulationJobs:
    return request.app.state.jobs  # starlette's state is untyped (Any)


def _live(request: Request) -> LiveSession:
    return request.app.state.live  # starlette's state is untyped (Any)


def _settings(request: Request) -> Settings:
    return request.app.state.settings  # starlette's state is untyped (Any)


StoreDep = Annotated["Store", Depends(_store)]
JobsDep = Annotated["SimulationJobs", Depends(_jobs)]
LiveDep = Annotated["LiveSession", Depends(_live)]
SettingsDep = Annotated["Settings", Depends(_settings)]
