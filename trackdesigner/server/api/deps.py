"""Route dependencies as ``Annotated`` aliases (resources created in the app's lifespan)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, Request


def _store(request: Request) -> Any:
    return request.app.state.store


def _jobs(request: Request) -> Any:
    return request.app.state.jobs


def _live(request: Request) -> Any:
    return request.app.state.live


def _settings(request: Request) -> Any:
    return request.app.state.settings


StoreDep = Annotated[Any, Depends(_store)]
JobsDep = Annotated[Any, Depends(_jobs)]
LiveDep = Annotated[Any, Depends(_live)]
SettingsDep = Annotated[Any, Depends(_settings)]
